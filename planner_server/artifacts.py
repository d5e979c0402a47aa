"""Artifact folders: ``config.json``, one ``<component>.safetensors`` each, ``manifest.json``.

The manifest records the command (its paths replaced by placeholders), seed, dataset id and content
hash, code version and the sha256 of every file, and never a machine path; folders are written to a temporary sibling and renamed into place; loading verifies hashes.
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


def _pathlike(text: str) -> bool:
    """A token that names a place on some machine: absolute, home-relative, or with a separator."""
    t = str(text)
    return t.startswith(("/", "~", "./", "../")) or "/" in t or "\\" in t or (len(t) > 2 and t[1] == ":" and t[2] in "/\\")


def _absolute(text: str) -> bool:
    t = str(text)
    return t.startswith(("/", "~")) or (len(t) > 2 and t[1] == ":" and t[2] in "/\\")


def portable_command(argv) -> str:
    """The command line with every path replaced by a placeholder named after its flag
    (``--data /work/x/data`` -> ``--data DATA``, a positional path -> ``PATH``): a manifest records
    what was run, never where (datasets are named by id and content hash beside it)."""
    out, prev = [], None
    for i, tok in enumerate(argv):
        tok = str(tok)
        if i == 0:
            out.append(Path(tok).name)
        elif tok.startswith("--") and "=" in tok:
            flag, _, val = tok.partition("=")
            out.append(f"{flag}={flag.lstrip('-').upper().replace('-', '_')}" if _pathlike(val) else tok)
        elif _pathlike(tok) and not tok.startswith("-"):
            out.append(prev.lstrip("-").upper().replace("-", "_") if prev and prev.startswith("--") else "PATH")
        else:
            out.append(tok)
        prev = tok
    return " ".join(out)


def portable(value):
    """``value`` (JSON-able) with every absolute path replaced by what it names, by content:
    a file -> ``{"name", "sha256"}``, an artifact folder -> ``{"name", "manifest_sha256"}``, anything
    else -> its last component. Used on everything an artifact folder records."""
    if isinstance(value, dict):
        return {k: portable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [portable(v) for v in value]
    if isinstance(value, str) and _absolute(value) and "\n" not in value and len(value) < 4096:
        p = Path(value).expanduser()
        try:
            if p.is_file():
                return {"name": p.name, "sha256": sha256_file(p)}
            if (p / MANIFEST).is_file():
                return {"name": p.name, "manifest_sha256": sha256_file(p / MANIFEST)}
        except OSError:
            pass
        return p.name
    return value


def check_no_machine_paths(manifest: dict) -> None:
    """Refuse a manifest that records a machine path (a dataset goes by id and content hash)."""
    def walk(v, where):
        if isinstance(v, dict):
            for k, x in v.items():
                walk(x, f"{where}.{k}")
        elif isinstance(v, (list, tuple)):
            for j, x in enumerate(v):
                walk(x, f"{where}[{j}]")
        elif isinstance(v, str) and where != "manifest.command" and _absolute(v):
            raise ArtifactError(f"{where} = {v!r}: a manifest records no machine path (name the dataset by "
                                f"dataset_id and dataset_sha256)")

    walk({k: v for k, v in manifest.items() if k != "files"}, "manifest")
    for tok in str(manifest.get("command", "")).split():
        if _absolute(tok) or _absolute(tok.partition("=")[2]):
            raise ArtifactError(f"manifest.command holds a machine path ({tok!r}); use portable_command")


def write_artifacts(out: Path, config: dict, tensors: Dict[str, Dict[str, torch.Tensor]],
                    extra_json: Optional[Dict[str, dict]] = None, manifest_extra: Optional[dict] = None) -> Path:
    """Write a complete artifact folder atomically (temp dir + rename)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        (tmp / CONFIG).write_text(json.dumps(portable(config), indent=2, sort_keys=True))
        for name, t in tensors.items():
            save_file({k: v.detach().cpu().contiguous() for k, v in t.items()}, str(tmp / f"{name}.safetensors"))
        for name, d in (extra_json or {}).items():
            (tmp / f"{name}.json").write_text(json.dumps(portable(d), indent=2, sort_keys=True))
        files = {p.name: sha256_file(p) for p in sorted(tmp.iterdir())}
        manifest = {"format": "mstt-artifacts/1", "code_version": code_version(),
                    "command": portable_command([Path(sys.argv[0]).name] + sys.argv[1:]), "files": files}
        manifest.update(portable(dict(manifest_extra or {})))
        check_no_machine_paths(manifest)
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


# what write_artifacts sets itself, and what older manifests recorded that is no longer kept
_MANIFEST_OWN = ("format", "code_version", "command", "files")
_MANIFEST_DROPPED = ("dataset_path",)


def reassemble(path: Path, out: Optional[Path] = None) -> dict:
    """Write an artifact folder again through :func:`write_artifacts` (tensors, config and the other
    JSON files as they are; the manifest's own fields kept, its command made portable, a recorded
    dataset path dropped), then check every file's sha256 is the one the old manifest listed.
    ``out`` defaults to ``path`` (in place). Returns the new manifest."""
    path = Path(path)
    old = verify(path, required=())
    config = load_config(path)
    tensors = {p.stem: load_file(str(p)) for p in sorted(path.glob("*.safetensors"))}
    extra = {p.stem: json.loads(p.read_text()) for p in sorted(path.glob("*.json")) if p.name not in (CONFIG, MANIFEST)}
    keep = {k: v for k, v in old.items() if k not in _MANIFEST_OWN + _MANIFEST_DROPPED}
    keep["code_version"] = old.get("code_version", code_version())        # the code that trained it
    keep["command"] = portable_command(str(old.get("command", "")).split()) if old.get("command") else None
    if keep["command"] is None:
        keep.pop("command")
    dest = write_artifacts(Path(out or path), config, tensors, extra_json=extra, manifest_extra=keep)
    new = read_manifest(dest)
    changed = sorted(k for k, v in old.get("files", {}).items() if new["files"].get(k) != v)
    if changed or set(new["files"]) != set(old.get("files", {})):
        raise ArtifactError(f"{path}: re-assembly changed {changed or sorted(set(new['files']) ^ set(old['files']))}")
    return new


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
