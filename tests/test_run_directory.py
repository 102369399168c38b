"""Object names of mesh paths and the run-directory rule: a scan never silently writes over another."""

from __future__ import annotations

import pytest

from nbvjax.scan import run_scan
from nbvjax.scan.run import RunDirectoryExists, prepare_run_directory
from nbvjax.sim.world import object_name


@pytest.mark.parametrize(
    ("spec", "name"),
    [
        ("../shared/data/ycb/003_cracker_box/nontextured.stl", "003_cracker_box"),
        ("ycb/022_windex_bottle/google_16k/textured.obj", "022_windex_bottle"),
        ("ycb/019_pitcher_base/poisson/textured.ply", "019_pitcher_base"),
        (
            "shapenet/02876657/1a7ba1f4c892e2da30711cdbdbc73924/models/model_normalized.obj",
            "1a7ba1f4c892e2da30711cdbdbc73924",
        ),
        ("meshes/mug.obj", "mug"),
        ("textured.obj", "textured"),  # nothing better to call it
        ("pill_bottle", "pill_bottle"),
    ],
)
def test_object_name_skips_generic_path_components(spec, name):
    assert object_name(spec) == name


def test_two_ycb_objects_get_two_names():
    a = object_name("ycb/003_cracker_box/google_16k/nontextured.stl")
    b = object_name("ycb/004_sugar_box/google_16k/nontextured.stl")
    assert a != b


def _fake_run(path):
    (path / "state").mkdir(parents=True)
    (path / "summary.json").write_text("{}")


def test_an_existing_run_is_kept_without_a_flag(tmp_path):
    out = tmp_path / "run"
    _fake_run(out)
    with pytest.raises(RunDirectoryExists, match="--resume.*--overwrite"):
        prepare_run_directory(out, resume=False, overwrite=False)
    assert (out / "summary.json").is_file()
    prepare_run_directory(out, resume=True, overwrite=False)  # resume reads it
    assert (out / "summary.json").is_file()
    prepare_run_directory(out, resume=False, overwrite=True)
    assert not out.exists()


def test_a_directory_that_is_not_a_run_is_never_deleted(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("years of work")
    with pytest.raises(RunDirectoryExists, match="holds no scan"):
        prepare_run_directory(out, resume=False, overwrite=True)
    assert (out / "thesis.tex").is_file()
    empty = tmp_path / "empty"
    empty.mkdir()
    prepare_run_directory(empty, resume=False, overwrite=False)  # an empty directory is fine
    with pytest.raises(ValueError, match="resume and overwrite"):
        prepare_run_directory(empty, resume=True, overwrite=True)


def test_run_scan_refuses_before_any_work(tmp_path):
    out = tmp_path / "run"
    _fake_run(out)
    with pytest.raises(RunDirectoryExists):
        run_scan("box", out=out)  # raises before the simulator is even built


def test_cli_exits_2_and_says_which_flag(tmp_path, capsys):
    from nbvjax.cli import main

    out = tmp_path / "run"
    _fake_run(out)
    assert main(["scan", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "already holds a scan" in err and "--resume" in err and "--overwrite" in err
    assert (out / "summary.json").is_file()
    with pytest.raises(SystemExit):  # argparse: the two flags exclude each other
        main(["scan", "--out", str(out), "--resume", "--overwrite"])


def test_complete_only_when_the_scan_ended_by_its_own_rule_after_a_view():
    from nbvjax.scan import ScanConfig
    from nbvjax.scan.state import ScanState

    state = ScanState(config=ScanConfig(), object_name="plate")
    state.finish("the initial grasp is not feasible (no reachable grasp with two finger contacts)", failed=True)
    assert state.done and not state.complete
    quiet = ScanState(config=ScanConfig(), object_name="plate")
    quiet.finish("no candidate grasp reaches t_q: the model is complete")
    assert not quiet.complete  # no view was ever taken
    quiet.views.append(object())  # type: ignore[arg-type]  # one view taken
    assert quiet.complete
