"""Artifact folders record no machine path: the writer makes the command portable, records a file
or folder named by an absolute path by its content hash, refuses a manifest that still holds one,
and re-assembles a folder with every file byte-identical."""
from __future__ import annotations

import json
import sys

import pytest
import torch

from planner_server import artifacts as art


def test_portable_command_keeps_what_was_run_not_where():
    argv = ["/opt/venv/bin/mstt-train", "runs/here", "--env", "maze2d", "--data", "/work/x/data/maze2d",
            "--out=/tmp/a/b", "--set", "critic.steps=3", "--tiny"]
    assert art.portable_command(argv) == ("mstt-train PATH --env maze2d --data DATA --out=OUT --set critic.steps=3 "
                                          "--tiny")


def test_writer_records_paths_by_content(tmp_path, monkeypatch):
    demo = tmp_path / "demo.csv"
    demo.write_text("0,0\n1,1\n")
    monkeypatch.setattr(sys, "argv", ["mstt-train", "--demo", str(demo), "--out", str(tmp_path / "out")])
    out = art.write_artifacts(tmp_path / "out", {"method": "x", "from": str(tmp_path / "nowhere")},
                              {"policy": {"w": torch.zeros(2)}},
                              manifest_extra={"dataset_id": "mstt/toy-v0", "demo": str(demo),
                                              "init": str(tmp_path / "out")})
    text = "".join(p.read_text() for p in out.glob("*.json"))
    assert str(tmp_path) not in text
    mf = art.read_manifest(out)
    assert mf["command"] == "mstt-train --demo DEMO --out OUT"
    assert mf["demo"] == {"name": "demo.csv", "sha256": art.sha256_file(demo)}
    assert mf["init"] == "out" and art.load_config(out)["from"] == "nowhere"      # not there (yet): its name
    with pytest.raises(art.ArtifactError, match="machine path"):
        art.check_no_machine_paths({"command": "x", "dataset_path": "/data/maze2d"})


def test_reassemble_keeps_every_file_and_drops_the_dataset_path(tmp_path):
    out = art.write_artifacts(tmp_path / "a", {"method": "x", "spec": {"name": "toy"}},
                              {"critic": {"w": torch.arange(6.0).reshape(2, 3)}}, extra_json={"train_stats": {"s": 1}},
                              manifest_extra={"dataset_id": "mstt/toy-v0", "dataset_sha256": "0" * 64, "seed": 3})
    mf = json.loads((out / "manifest.json").read_text())
    mf.update(dataset_path="/machine/data/toy", command="mstt-train --data /machine/data/toy --out /tmp/a",
              code_version="0.0.1+old")
    (out / "manifest.json").write_text(json.dumps(mf))          # an old-style manifest
    before = dict(mf["files"])
    new = art.reassemble(out)
    assert new["files"] == before and "dataset_path" not in new
    assert new["command"] == "mstt-train --data DATA --out OUT" and new["code_version"] == "0.0.1+old"
    assert new["seed"] == 3 and new["dataset_sha256"] == "0" * 64
    art.verify(out, required=("critic",))
