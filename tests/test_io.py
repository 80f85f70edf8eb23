"""Every kind of bad file ends with exit 2 and one line naming the file, problem and field."""

import json
import subprocess
import sys

import numpy as np
import pytest

from cdmp.cli import main
from cdmp.io import (
    InputError,
    load_plans,
    load_problems,
    save_plans,
    save_problems,
    write_json,
)
from cdmp.types import PlanRecord, PlanResult

GOOD = {
    "format": "cdmp.problems/v1",
    "robot": "disk2d",
    "robot_params": {"radius": 0.03},
    "bounds": [[-1.0, -1.0], [1.0, 1.0]],
    "problems": [
        {
            "id": "p-0007",
            "obstacles": [
                {"type": "box", "center": [0.1, -0.3], "size": [0.4, 0.05], "angle": 0.3},
                {"type": "circle", "center": [0.5, 0.5], "radius": 0.12},
            ],
            "start": [-0.8, -0.8],
            "goal": [0.8, 0.7],
        },
    ],
}


def _variant(edit):
    d = json.loads(json.dumps(GOOD))
    edit(d)
    return d


def _set(path, value):
    def edit(d):
        obj = d
        for k in path[:-1]:
            obj = obj[k]
        obj[path[-1]] = value

    return edit


def _del(path):
    def edit(d):
        obj = d
        for k in path[:-1]:
            obj = obj[k]
        del obj[path[-1]]

    return edit


P = ("problems", 0)
BAD = [
    ("missing field", _del((*P, "goal")), "p-0007", "goal", "missing"),
    ("wrong length", _set((*P, "start"), [0.1, 0.2, 0.3]), "p-0007", "start", "expected 2"),
    ("NaN", _set((*P, "goal"), [float("nan"), 0.0]), "p-0007", "goal", "NaN"),
    (
        "negative radius",
        _set((*P, "obstacles", 1, "radius"), -0.1),
        "p-0007",
        "obstacles[1].radius",
        "must be > 0",
    ),
    (
        "unknown type",
        _set((*P, "obstacles", 0, "type"), "hexagon"),
        "p-0007",
        "obstacles[0].type",
        "unknown obstacle type",
    ),
    ("unknown format", _set(("format",), "cdmp.problems/v9"), None, "format", "unknown format"),
    ("unknown robot", _set(("robot",), "r2d2"), None, "robot", "unknown robot"),
    ("bad bounds", _set(("bounds",), [[1, 1], [-1, -1]]), None, "bounds", "below"),
    (
        "zero box size",
        _set((*P, "obstacles", 0, "size"), [0.0, 0.1]),
        "p-0007",
        "obstacles[0].size",
        "> 0",
    ),
]


@pytest.mark.parametrize("name,edit,pid,field,msg", BAD, ids=[b[0] for b in BAD])
def test_bad_problem_files(tmp_path, capsys, name, edit, pid, field, msg):
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(_variant(edit)))
    with pytest.raises(InputError) as e:
        load_problems(f)
    assert e.value.field == field and e.value.problem_id == pid
    code = main(["check", str(f)])
    err = capsys.readouterr().err
    assert code == 2
    line = err.strip()
    assert "\n" not in line and "Traceback" not in line
    assert str(f) in line and f"'{field}'" in line and msg in line
    if pid:
        assert pid in line


def test_not_json_at_all(tmp_path, capsys):
    f = tmp_path / "x.json"
    f.write_text("this is not json {")
    assert main(["bench", "--problems", str(f)]) == 2
    err = capsys.readouterr().err
    assert "not valid JSON" in err and str(f) in err


def test_missing_file(tmp_path, capsys):
    assert main(["check", str(tmp_path / "nope.json")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_start_in_collision_strict_and_lenient(tmp_path, capsys):
    f = tmp_path / "c.json"
    # start inside the circle
    f.write_text(json.dumps(_variant(_set((*P, "start"), [0.5, 0.5]))))
    assert main(["check", str(f), "--strict"]) == 2
    err = capsys.readouterr().err
    assert "p-0007" in err and "'start'" in err and "in collision" in err
    out = tmp_path / "r.json"
    assert main(["bench", "--problems", str(f), "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["n_invalid"] == 1
    assert r["planners"]["rrt-connect"]["per_problem"][0]["valid"] is False
    assert main(["bench", "--problems", str(f), "--strict", "--out", str(tmp_path / "s.json")]) == 2
    assert not (tmp_path / "s.json").exists()  # no half-written output


def test_no_traceback_from_the_real_command(tmp_path):
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(_variant(_del((*P, "start")))))
    p = subprocess.run(
        [sys.executable, "-m", "cdmp.cli", "check", str(f)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    assert p.stderr.strip().count("\n") == 0 and "'start'" in p.stderr


def test_round_trip(tmp_path):
    f = tmp_path / "p.json"
    f.write_text(json.dumps(GOOD))
    ps = load_problems(f)
    save_problems(tmp_path / "q.json", ps)
    again = load_problems(tmp_path / "q.json")
    assert json.loads((tmp_path / "q.json").read_text())["problems"] == GOOD["problems"]
    assert again.problems[0].obstacles == ps.problems[0].obstacles
    rec = PlanRecord(candidates=4, violations=3, violations_after=0, fallback="segments")
    rec.stages = {"observe": 0.01, "sample-L2": 0.02}
    rec.detail = {"x": 1}
    plans = [("p-0007", PlanResult(np.zeros((5, 2)), 0.1, rec)), ("p-8", PlanResult(None))]
    save_plans(tmp_path / "pl.json", "rrt-connect", str(f), plans)
    name, back = load_plans(tmp_path / "pl.json", dof=2)
    assert name == "rrt-connect" and back["p-8"].trajectory is None
    assert back["p-0007"].trajectory.shape == (5, 2)
    assert back["p-0007"].record == rec  # the typed record survives the file


def test_plans_written_before_the_record_still_read(tmp_path):
    f = tmp_path / "old.json"
    row = {"id": "a", "trajectory": [[0, 0], [1, 1]], "time_s": 0.1, "info": {"candidates": 2}}
    f.write_text(json.dumps({"format": "cdmp.plans/v1", "planner": "cascade", "plans": [row]}))
    _, back = load_plans(f, dof=2)
    assert back["a"].record.detail == {"candidates": 2}
    row["record"] = "not a record"
    f.write_text(json.dumps({"format": "cdmp.plans/v1", "planner": "cascade", "plans": [row]}))
    with pytest.raises(InputError, match="record"):
        load_plans(f, dof=2)


def test_writes_are_atomic(tmp_path, monkeypatch):
    target = tmp_path / "out.json"
    target.write_text('{"old": true}')

    class Boom:
        pass

    with pytest.raises(TypeError):
        write_json(target, {"bad": Boom()})
    assert json.loads(target.read_text()) == {"old": True}
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]
