import json

import pytest

from cdmp.cli import main

pytestmark = pytest.mark.ompl


def test_problems_plan_bench_show(tmp_path):
    probs = tmp_path / "p.json"
    assert (
        main(["problems", "--domain", "nav2d", "--num", "6", "--seed", "9", "--out", str(probs)])
        == 0
    )
    data = json.loads(probs.read_text())
    assert data["format"] == "cdmp.problems/v1" and len(data["problems"]) == 6
    plans = tmp_path / "plans.json"
    assert (
        main(["plan", "--problems", str(probs), "--planner", "rrt-connect", "--out", str(plans)])
        == 0
    )
    pl = json.loads(plans.read_text())
    assert pl["format"] == "cdmp.plans/v1" and all(r["trajectory"] for r in pl["plans"])
    res = tmp_path / "r.json"
    assert (
        main(
            [
                "bench",
                "--problems",
                str(probs),
                "--planner",
                "rrt-connect",
                "--out",
                str(res),
                "--plans-dir",
                str(tmp_path / "pd"),
            ]
        )
        == 0
    )
    assert json.loads(res.read_text())["planners"]["rrt-connect"]["success_rate"] == 1.0
    fig = tmp_path / "fig.png"
    assert main(["show", str(probs), "--plans", str(plans), "--out", str(fig)]) == 0
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_demo(tmp_path):
    assert main(["demo", "--out", str(tmp_path), "--planner", "rrt-connect"]) == 0
    assert (tmp_path / "demo.png").stat().st_size > 10_000
    r = json.loads((tmp_path / "results.json").read_text())
    assert r["planners"]["rrt-connect"]["success_rate"] == 1.0


def test_learned_planner_options_reach_the_planner(tmp_path):
    """`cdmp plan --planner cascade` with the bundled checkpoint and sampling options."""
    src = tmp_path / "p.json"
    assert main(["problems", "--num", "2", "--seed", "4", "--out", str(src)]) == 0
    out = tmp_path / "plans.json"
    assert (
        main(
            [
                "plan",
                "--problems",
                str(src),
                "--planner",
                "cascade",
                "--candidates",
                "2",
                "--top-candidates",
                "4",
                "--sample-steps",
                "3",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    rows = json.loads(out.read_text())["plans"]
    assert all(r["record"]["candidates"] == 2 and len(r["trajectory"]) == 65 for r in rows)


def test_report_from_saved_results_merges_planners(tmp_path):
    import json
    import subprocess
    import sys

    from cdmp.io import save_problems
    from cdmp.scenes.nav2d import make_problem_set

    probs = tmp_path / "p.json"
    save_problems(probs, make_problem_set(4, seed=9))
    cli = [sys.executable, "-m", "cdmp.cli"]
    for name in ("rrt-connect", "rrt"):
        args = ["bench", "--problems", str(probs), "--planner", name]
        args += ["--out", str(tmp_path / f"{name}.json")]
        r = subprocess.run([*cli, *args], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
    out = tmp_path / "rep"
    files = f"{tmp_path / 'rrt-connect.json'},{tmp_path / 'rrt.json'}"
    args = ["report", "--results", files, "--out", str(out), "--problems"]
    r = subprocess.run([*cli, *args, str(probs)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    merged = json.loads((out / "results.json").read_text())
    assert set(merged["planners"]) == {"rrt-connect", "rrt"} and merged["robot"] == "disk2d"
    table2 = (out / "README.md").read_text().split("## Table 2")[1]
    assert "paper success % (2D)" in table2  # the paper's figures beside ours
    assert [ln for ln in table2.splitlines() if ln.startswith("| rrt-connect")][0].endswith(
        "| 100.0 |"
    )
    other = tmp_path / "q.json"
    save_problems(other, make_problem_set(4, seed=10))
    r = subprocess.run([*cli, *args, str(other)], capture_output=True, text=True)
    assert r.returncode == 2 and "problems_file" in r.stderr


def test_timed_plans_and_their_animation(tmp_path):
    """`cdmp plan --timed` writes times under the disk's limits, checked along the timed
    path; `cdmp show --out F.gif` plays them at that speed (one frame per 1/20 s)."""
    from PIL import Image

    probs = tmp_path / "p.json"
    main(["problems", "--domain", "nav2d", "--num", "3", "--seed", "9", "--out", str(probs)])
    plans = tmp_path / "plans.json"
    args = ["plan", "--problems", str(probs), "--planner", "rrt-connect", "--out", str(plans)]
    assert main(args + ["--timed", "--speed-scale", "0.5"]) == 0
    rows = json.loads(plans.read_text())["plans"]
    for r in rows:
        timed = r["timed"]
        assert timed["collision_free"] is True
        assert timed["positions"][0] == r["trajectory"][0]
        assert timed["positions"][-1] == r["trajectory"][-1]
        assert max(abs(v) for row in timed["velocities"] for v in row) <= 0.5 + 1e-6
        assert timed["duration_s"] == timed["t"][-1] > 0
    gif = tmp_path / "a.gif"
    assert main(["show", str(probs), "--plans", str(plans), "--out", str(gif)]) == 0
    longest = max(r["timed"]["duration_s"] for r in rows)
    frames = Image.open(gif).n_frames
    assert abs(frames - (longest * 20 + 11)) <= 2
    assert main(args + ["--timed", "--speed-scale", "2"]) == 2  # refused before planning


def test_train_init_names_a_checkpoint_or_is_refused(tmp_path, capsys):
    """``cdmp train --init`` takes a run folder or a bundled name; anything else is an input
    error that lists the bundled ones."""
    from cdmp.cli import main

    rc = main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "r"), "--init", "nope"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "--init" in err and "panda-cascade" in err


def test_train_augment_is_refused_where_it_is_not_exact(panda_tiny_data, tmp_path, capsys):
    """``--augment d4`` turns 2D image problems only: on a Panda dataset, or for mpinets,
    an input error that names the option (exit 2), before any training."""
    from cdmp.cli import main

    base = ["train", "--out", str(tmp_path / "r"), "--augment", "d4", "--steps", "1"]
    assert main([*base, "--data", str(panda_tiny_data)]) == 2
    err = capsys.readouterr().err
    assert "--augment" in err and "manifest.json" in err
    assert main([*base, "--data", str(tmp_path), "--method", "mpinets"]) == 2
    assert "--augment" in capsys.readouterr().err
    assert not (tmp_path / "r" / "train" / "level-2").exists()


def test_train_detour_power_is_refused_for_mpinets_and_below_zero(tmp_path, capsys):
    """``--detour-power`` draws the diffusion models' problems by their detour: mpinets
    draws its own, so other than 0 it is an input error naming the option (exit 2); a
    negative power is a usage error (exit 2) before any data are read."""
    from cdmp.cli import main

    base = ["train", "--data", str(tmp_path), "--out", str(tmp_path / "r"), "--steps", "1"]
    assert main([*base, "--method", "mpinets", "--detour-power", "2"]) == 2
    assert "--detour-power" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main([*base, "--detour-power", "-1"])
    assert e.value.code == 2 and "--detour-power" in capsys.readouterr().err
    assert not (tmp_path / "r" / "train").exists()


def test_train_level_steps_that_do_not_fit_are_refused(panda_tiny_data, tmp_path, capsys):
    """``--level-steps`` sets each level's sub-sampling step: steps that do not fit the
    data's plans (49 states: T = 48, and 48 / 16 is odd), a count other than ``--levels``,
    or mpinets (no levels) are input errors naming the option (exit 2), before any training;
    text that is not integers is a usage error."""
    from cdmp.cli import main

    base = ["train", "--data", str(panda_tiny_data), "--out", str(tmp_path / "r"), "--steps", "1"]
    assert main([*base, "--level-steps", "1,16"]) == 2
    err = capsys.readouterr().err
    assert "--level-steps" in err and "manifest.json" in err and "49 states" in err
    assert main([*base, "--level-steps", "1,4", "--levels", "3"]) == 2
    assert "2 steps" in capsys.readouterr().err
    assert main([*base, "--level-steps", "1"]) == 2
    assert "2 or 3 levels" in capsys.readouterr().err
    assert main([*base, "--level-steps", "1,4", "--method", "mpinets"]) == 2
    assert "--level-steps" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main([*base, "--level-steps", "1,x"])
    assert e.value.code == 2 and "--level-steps" in capsys.readouterr().err
    assert not (tmp_path / "r" / "train" / "level-2").exists()


def test_train_local_features_are_refused_off_2d_images(panda_tiny_data, tmp_path, capsys):
    """``--local-features`` reads a 2D image at each state: on a Panda dataset or for mpinets
    an input error naming the option (exit 2), before any training; a negative count is a
    usage error."""
    from cdmp.cli import main

    base = ["train", "--out", str(tmp_path / "r"), "--steps", "1", "--local-features", "8"]
    assert main([*base, "--data", str(panda_tiny_data)]) == 2
    err = capsys.readouterr().err
    assert "--local-features" in err and "manifest.json" in err
    assert main([*base, "--data", str(tmp_path), "--method", "mpinets"]) == 2
    assert "--local-features" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main([*base[:-1], "-2", "--data", str(tmp_path)])
    assert e.value.code == 2 and "--local-features" in capsys.readouterr().err
    assert not (tmp_path / "r" / "train" / "level-2").exists()


def test_checkpoint_takes_a_bundled_name_or_is_refused(tmp_path, capsys):
    """``--checkpoint`` takes a run folder or a bundled checkpoint's name, as ``--init`` does;
    a name that is neither is an input error that lists the bundled ones."""
    probs = tmp_path / "p.json"
    assert main(["problems", "--num", "2", "--seed", "9", "--out", str(probs)]) == 0
    args = ["plan", "--problems", str(probs), "--planner", "cascade-norepair",
            "--out", str(tmp_path / "plans.json"), "--checkpoint"]  # fmt: skip
    assert main([*args, "disk2d-cascade"]) == 0
    capsys.readouterr()
    assert main([*args, "nope"]) == 2
    err = capsys.readouterr().err
    assert "--checkpoint" in err and "disk2d-cascade" in err


def test_fallback_planner_reaches_the_fallback_or_is_refused(tmp_path, capsys, expert_configs):
    """``--fallback-planner`` names the OMPL planner of cascade-fallback's re-plans; a name
    OMPL's registry does not hold is an input error that names the option."""
    probs = tmp_path / "p.json"
    assert main(["problems", "--num", "3", "--seed", "9", "--out", str(probs)]) == 0
    out = tmp_path / "plans.json"
    # a one-step draw held to a wide margin: plans the fallback has to mend (no budget: on a
    # loaded machine the draw alone could spend 1 s, and the fallback would not run)
    args = ["plan", "--problems", str(probs), "--planner", "cascade-fallback", "--out",
            str(out), "--repair-rounds", "0", "--attempts", "1", "--replan-rounds", "0",
            "--sample-steps", "1", "--candidates", "1", "--top-candidates", "1",
            "--check-margin", "0.03", "--fallback-looks", "0", "--time-limit", "inf",
            "--fallback-planner"]  # fmt: skip
    expert_configs.clear()
    assert main([*args, "lbkpiece"]) == 0
    ran = [r["record"]["fallback"] for r in json.loads(out.read_text())["plans"]]
    assert any(how is not None for how in ran)  # the fallback ran on some plan ...
    assert "lbkpiece" in {c.planner for c in expert_configs if c is not None}  # ... as asked
    capsys.readouterr()
    for name in ("rrt-konnect", "ompl:RRTKonnect"):
        assert main([*args, name]) == 2
        err = capsys.readouterr().err
        assert "--fallback-planner" in err and "lbkpiece" in err


def test_an_ompl_class_ompl_lacks_is_refused_as_a_planner(tmp_path, capsys):
    """``--planner ompl:Name`` is checked against OMPL's planners before anything plans: an
    input error that names the option and the class."""
    probs = tmp_path / "p.json"
    assert main(["problems", "--num", "2", "--seed", "9", "--out", str(probs)]) == 0
    capsys.readouterr()
    args = ["bench", "--problems", str(probs), "--out", str(tmp_path / "r.json"), "--planner"]
    assert main([*args, "ompl:RRTKonnect"]) == 2
    err = capsys.readouterr().err
    assert "--planner" in err and "RRTKonnect" in err
    assert main([*args, "ompl:RRTConnect"]) == 0
