"""Every command's outputs are checked before any work: an output that cannot be written is one
line and exit status 2 at once, and nothing is written."""

import os
import time
from pathlib import Path

import pytest

from handgraph.clients.cli.main import main
from handgraph.estimators.io import write_detections, write_rig_toml
from handgraph.estimators.simulation import simulate

# Each command with placeholders: OUT (the output under test), RIG, DET (real small inputs),
# VIDEO (a video that does not exist: reaching it would be an error about --videos, not --out),
# MODEL (a file input). INPUT names the argument an "--out equal to an input" case reuses.
COMMANDS = {
    "smooth": (["smooth", "--rig", "RIG", "--detections", "DET", "--out", "OUT"], "file", ".jsonl", "DET"),
    "smooth --server": (
        ["smooth", "--rig", "RIG", "--detections", "DET", "--out", "OUT", "--server", "127.0.0.1:9"], "file", ".npz", "DET"
    ),
    "detect": (["detect", "--videos", "VIDEO", "--rig", "RIG", "--out", "OUT"], "file", ".jsonl", "DET_AS_VIDEO"),
    "run": (["run", "--videos", "VIDEO", "--rig", "RIG", "--out", "OUT"], "file", ".jsonl", "DET_AS_VIDEO"),
    "run --detections-out": (
        ["run", "--videos", "VIDEO", "--rig", "RIG", "--out", "POSES", "--detections-out", "OUT"], "file", ".jsonl", "POSES"
    ),
    "import-caliscope": (["import-caliscope", "--csv", "CSV", "--rig", "RIG", "--out", "OUT"], "file", ".jsonl", "CSV_LINK"),
    "render": (["render", "--videos", "FRAMES", "--rig", "RIG", "--detections", "DET", "--out", "OUT"], "folder", "", "FRAMES"),
    "simulate": (["simulate", "--frames", "300", "--model", "MODEL", "--out", "OUT"], "folder", "", "MODEL"),
    "demo": (["demo", "--frames", "300", "--out", "OUT"], "folder", "", None),
    "kinematics": (["kinematics", "--poses", "POSES", "--out", "OUT"], "folder", "", "POSES"),
    "report": (["report", "--poses", "POSES", "--out", "OUT"], "file", ".html", "POSES"),
    "sample-clip": (["sample-clip", "--frames", "4", "--wheel", "MODEL", "--out", "OUT"], "folder", "", "MODEL"),
    "batch": (["batch", "--manifest", "MODEL", "--out", "OUT"], "folder", "", "MODEL"),  # the file as its manifest
}


@pytest.fixture
def inputs(tmp_path):
    seq = simulate(3, 3, noise_px=1.0, seed=1)
    write_rig_toml(seq.rig, tmp_path / "rig.toml")
    write_detections(seq.detections, tmp_path / "det.jsonl")
    (tmp_path / "model.toml").write_text("[detector]\n")
    (tmp_path / "holistic.csv").write_text("sync_index,port,frame_index,frame_time,point_id,img_loc_x,img_loc_y\n")
    (tmp_path / "link.jsonl").symlink_to(tmp_path / "holistic.csv")  # a link: the same file by another name
    (tmp_path / "frames").mkdir()
    return tmp_path


@pytest.fixture
def unwritable(tmp_path):
    """A folder this process cannot write to (root ignores permissions: /sys refuses even root)."""
    if os.geteuid() == 0:
        folder = Path("/sys")
        if os.access(folder, os.W_OK) and _can_create(folder):
            pytest.skip("no folder here refuses root")
        yield folder
        return
    folder = tmp_path / "read-only"
    folder.mkdir()
    folder.chmod(0o500)
    yield folder
    folder.chmod(0o700)


def _can_create(folder: Path) -> bool:
    try:
        (folder / ".probe").touch()
    except OSError:
        return False
    (folder / ".probe").unlink()
    return True


def _argv(command: str, inputs: Path, out: Path) -> list[str]:
    template = COMMANDS[command][0]
    values = {
        "OUT": str(out), "RIG": str(inputs / "rig.toml"), "DET": str(inputs / "det.jsonl"),
        "VIDEO": str(inputs / "missing.mp4"), "MODEL": str(inputs / "model.toml"), "CSV": str(inputs / "holistic.csv"),
        "FRAMES": str(inputs / "frames"), "POSES": str(inputs / "poses.jsonl"),
    }  # fmt: skip
    argv = [values.get(a, a) for a in template]
    if COMMANDS[command][3] == "DET_AS_VIDEO":  # a detections file given as a video, and as --out
        argv[argv.index(str(inputs / "missing.mp4"))] = str(inputs / "det.jsonl")
    return argv


def _tree(folder: Path) -> dict:
    return {p: (p.stat().st_size, p.stat().st_mtime_ns) for p in folder.rglob("*") if not p.is_symlink()}


def _refused(command, inputs, out, capsys, option="--out"):
    before = _tree(inputs)
    started = time.perf_counter()
    code = main(_argv(command, inputs, out))
    elapsed = time.perf_counter() - started
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err and f"{option} {out}" in err, err
    assert elapsed < 2.0, f"{command} worked for {elapsed:.1f} s before refusing its output"
    assert _tree(inputs) == before  # nothing written, nothing changed
    return err


@pytest.mark.parametrize("command", list(COMMANDS))
def test_an_unwritable_folder_is_refused_before_any_work(command, inputs, unwritable, capsys):
    kind, suffix = COMMANDS[command][1:3]
    out = unwritable / (f"out{suffix}" if kind == "file" else "out")
    option = "--detections-out" if command == "run --detections-out" else "--out"
    assert "cannot write" in _refused(command, inputs, out, capsys, option)


@pytest.mark.parametrize("command", list(COMMANDS))
def test_the_wrong_kind_of_path_is_refused_before_any_work(command, inputs, capsys):
    kind, suffix = COMMANDS[command][1:3]
    if kind == "file":  # a folder whose name looks like a file
        out = inputs / f"folder{suffix}"
        out.mkdir()
        words = "is a folder"
    else:  # a file that is no input
        out = inputs / "notes.txt"
        out.write_text("notes\n")
        words = "is not a folder"
    option = "--detections-out" if command == "run --detections-out" else "--out"
    assert words in _refused(command, inputs, out, capsys, option)


@pytest.mark.parametrize("command", [c for c in COMMANDS if COMMANDS[c][3] is not None])
def test_an_output_that_is_an_input_is_refused_before_any_work(command, inputs, capsys):
    name = COMMANDS[command][3]
    out = {
        "DET": inputs / "det.jsonl", "DET_AS_VIDEO": inputs / "det.jsonl", "MODEL": inputs / "model.toml",
        "CSV_LINK": inputs / "link.jsonl", "FRAMES": inputs / "frames", "POSES": inputs / "poses.jsonl",
    }[name]  # fmt: skip
    if command == "run --detections-out":
        assert "is also --out" in _refused(command, inputs, out, capsys, "--detections-out")
    else:
        assert "is also an input" in _refused(command, inputs, out, capsys)


def test_a_missing_output_folder_is_created(inputs, capsys):
    out = inputs / "new" / "deeper" / "poses.jsonl"
    assert main(["smooth", "--rig", str(inputs / "rig.toml"), "--detections", str(inputs / "det.jsonl"), "--out", str(out), "--method", "dlt"]) == 0
    assert out.is_file() and not list(out.parent.glob(".*"))  # no temporary file left beside it
