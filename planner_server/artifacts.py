"""Artifact folders: ``config.json``, one ``<component>.safetensors`` each, ``manifest.json``.

The manifest records the command, seed, dataset id and hash, code version and the sha256 of every
file; folders are written to a temporary sibling and renamed into place; loading verifies hashes.
No pickle anywhere: tensors go through safetensors, everything else is JSON.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Dict, Optional

import torch
from safetensors.torch import load_file, save_file

COMPONENTS = ("tokenizer", "diffuser", "critic")
MANIFEST = "manifest.json"
CONFIG = "config.json"


class ArtifactError(RuntimeError):
    pass


def prefixed(prefix: str, sd) -> Dict[str, torch.Tensor]:
    """A component's tensors under ``prefix.`` (one safetensors file holds weights and statistics)."""
    return {f"{prefix}.{k}": v for k, v in sd.items()}


def sub(tensors, prefix: str) -> Dict[str, torch.Tensor]:
    """The tensors under ``prefix.``, with the prefix taken off (the inverse of :func:`prefixed`)."""
    return {k[len(prefix) + 1:]: v for k, v in tensors.items() if k.startswith(prefix + ".")}


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def code_version() -> str:
    from planner_server import __version__

    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=Path(__file__).parent,
                             capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        rev = ""
    return f"{__version__}+{rev}" if rev else __version__


def write_artifacts(out: Path, config: dict, tensors: Dict[str, Dict[str, torch.Tensor]],
                    extra_json: Optional[Dict[str, dict]] = None, manifest_extra: Optional[dict] = None) -> Path:
    """Write a complete artifact folder atomically (temp dir + rename)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        (tmp / CONFIG).write_text(json.dumps(config, indent=2, sort_keys=True))
        for name, t in tensors.items():
            save_file({k: v.detach().cpu().contiguous() for k, v in t.items()}, str(tmp / f"{name}.safetensors"))
        for name, d in (extra_json or {}).items():
            (tmp / f"{name}.json").write_text(json.dumps(d, indent=2, sort_keys=True))
        files = {p.name: sha256_file(p) for p in sorted(tmp.iterdir())}
        manifest = {"format": "mstt-artifacts/1", "code_version": code_version(),
                    "command": " ".join([Path(sys.argv[0]).name] + sys.argv[1:]), "files": files}
        manifest.update(manifest_extra or {})
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=True))
        if out.exists():
            old = out.with_name(f".{out.name}.old-{os.getpid()}")
            out.rename(old)
            tmp.rename(out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def read_manifest(path: Path) -> dict:
    path = Path(path)
    mf = path / MANIFEST
    if not mf.is_file():
        raise ArtifactError(f"{path}: not an artifact folder (missing {MANIFEST})")
    try:
        return json.loads(mf.read_text())
    except json.JSONDecodeError as e:
        raise ArtifactError(f"{mf}: corrupt manifest ({e})") from None


def manifest_hash(path: Path) -> str:
    return sha256_file(Path(path) / MANIFEST)


def verify(path: Path, required=COMPONENTS) -> dict:
    """Check every file listed in the manifest exists and matches its sha256; returns the manifest."""
    path = Path(path)
    manifest = read_manifest(path)
    files = manifest.get("files", {})
    for name in [CONFIG] + [f"{c}.safetensors" for c in required]:
        if name not in files:
            raise ArtifactError(f"{path}: the manifest lists no {name}")
    for name, digest in files.items():
        p = path / name
        if not p.is_file():
            raise ArtifactError(f"{path}: missing file {name} (listed in the manifest)")
        if sha256_file(p) != digest:
            raise ArtifactError(f"{path}: {name} is corrupt (sha256 does not match the manifest)")
    return manifest


def load_tensors(path: Path, component: str) -> Dict[str, torch.Tensor]:
    return load_file(str(Path(path) / f"{component}.safetensors"))


def load_config(path: Path) -> dict:
    return json.loads((Path(path) / CONFIG).read_text())


def load_weights(module: torch.nn.Module, tensors: Dict[str, torch.Tensor], prefix: str, where) -> torch.nn.Module:
    """``module.load_state_dict(sub(tensors, prefix))``, a mismatch as a one-line ``ArtifactError``."""
    try:
        module.load_state_dict(sub(tensors, prefix))
    except (RuntimeError, KeyError) as e:
        raise ArtifactError(f"{where}: weights do not match config.json ({str(e).splitlines()[0]})") from None
    return module


def write_method_artifacts(out, method: str, spec, config: dict, tensors: Dict[str, Dict[str, torch.Tensor]],
                           stats: dict, data_meta: dict, seed: int, extra_manifest: Optional[dict] = None) -> Path:
    """A method's artifact folder: ``config.json`` = {"method", "spec", **config}, the tensors, the
    training stats (``train_stats.json``) and a manifest naming the dataset by id and content hash."""
    cfg = {"method": method, "spec": spec.to_dict(), **config}
    mf = {"seed": seed, "env": spec.name, "method": method, "dataset_id": data_meta.get("dataset_id"),
          "dataset_sha256": data_meta.get("content_sha256"), **(extra_manifest or {})}
    return write_artifacts(Path(out), cfg, tensors, extra_json={"train_stats": stats}, manifest_extra=mf)


def read_method_artifacts(path, method: str, components):
    """Verify a folder and check it holds ``method``; returns (config, {component: tensors}, manifest)."""
    path = Path(path)
    manifest = verify(path, required=tuple(components))
    cfg = load_config(path)
    if cfg.get("method", "mstt") != method:
        raise ArtifactError(f"{path}: config.json says method {cfg.get('method')!r}, not {method!r}")
    return cfg, {c: load_tensors(path, c) for c in components}, manifest
