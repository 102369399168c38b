"""RUN_DIR reading: the synthetic run loads; missing or broken files raise RunDirError naming the file."""

import json
import shutil

import numpy as np
import pytest
from rundir_fixture import cached_run_dir

from nbvjax.rundir import HISTORY, MESH, SUMMARY, VOLUME, RunDirError, load_run, view_mesh_name
from nbvjax.surface import ConfidenceMesh


@pytest.fixture(scope="session")
def run_dir(tmp_path_factory):
    return cached_run_dir(tmp_path_factory)


@pytest.fixture
def copy(run_dir, tmp_path):
    dst = tmp_path / "run"
    shutil.copytree(run_dir, dst)
    return dst


def _edit(path, fn):
    data = json.loads(path.read_text())
    fn(data)
    path.write_text(json.dumps(data))


def test_load_run_reads_history_and_meshes(run_dir):
    run = load_run(run_dir)
    assert run.num_views == 3 and len(run.grasps) == 1
    assert run.summary["object"] == "sphere" and run.urdf_path is None
    assert len(run.joint_names) == len(run.q(0))
    mesh = run.mesh_at(2)
    assert isinstance(mesh, ConfidenceMesh) and mesh.hole_filled.any() and (mesh.confidence() > 0.9).any()
    assert run.mesh_at(2) is mesh  # cached
    assert len(run.final_mesh().vertices) == len(mesh.vertices)
    c0, c2 = run.candidates(0), run.candidates(2)
    assert c0["T_obj_cam"].shape == (0, 4, 4) and c0["chosen"] == -1
    n = len(c2["quality"])
    assert n >= 8 and c2["T_obj_cam"].shape == (n, 4, 4) and c2["reachable"].shape == (n,) and 0 <= c2["chosen"] < n
    # the chosen candidate is the view taken; used directions are the views' optical axes
    np.testing.assert_allclose(c2["T_obj_cam"][c2["chosen"]], np.asarray(run.view(2)["T_obj_cam"]))
    np.testing.assert_allclose(run.used_directions()[1], np.asarray(run.view(1)["T_obj_cam"])[:3, 2])
    assert run.has_volume and run.load_volume().shape == (27, 27, 27)
    with pytest.raises(IndexError):
        run.view(3)


def test_missing_or_not_a_directory(tmp_path):
    with pytest.raises(RunDirError, match="does not exist"):
        load_run(tmp_path / "nope")
    (tmp_path / "file").write_text("x")
    with pytest.raises(RunDirError, match="not a directory"):
        load_run(tmp_path / "file")


@pytest.mark.parametrize("name", [SUMMARY, HISTORY, MESH, view_mesh_name(1)])
def test_missing_file_is_named(copy, name):
    (copy / name).unlink()
    with pytest.raises(RunDirError, match="incomplete") as e:
        load_run(copy)
    assert name in str(e.value) and "Traceback" not in str(e.value)


def test_malformed_json(copy):
    (copy / HISTORY).write_text('{"version": 1, "views": [')
    with pytest.raises(RunDirError, match="history.json.*not valid JSON"):
        load_run(copy)
    (copy / SUMMARY).write_text("[1, 2]")
    with pytest.raises(RunDirError, match="summary.json.*JSON object"):
        load_run(copy)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda h: h.pop("views"), r"lacks \['views'\]"),
        (lambda h: h.update(version=7), "unsupported history version 7"),
        (
            lambda h: h["views"][1].update(T_obj_cam=[[1, 0], [0, 1]]),
            r"views\[1\].T_obj_cam must be a finite array of shape \(4, 4\)",
        ),
        (lambda h: h["views"][1].update(q=[0.0]), r"views\[1\].q"),
        (lambda h: h["views"][2].update(grasp=5), r"views\[2\].grasp = 5 is not a grasp index"),
        (lambda h: h["views"][2]["candidates"].update(quality=[0.1]), "lists of one length"),
        (lambda h: h["views"][2]["candidates"].update(chosen=99), "chosen = 99"),
    ],
)
def test_bad_history_fields(copy, edit, message):
    _edit(copy / HISTORY, edit)
    with pytest.raises(RunDirError, match=message):
        load_run(copy)


def test_summary_missing_key(copy):
    _edit(copy / SUMMARY, lambda s: s.pop("coverage"))
    with pytest.raises(RunDirError, match=r"summary.json.*lacks \['coverage'\]"):
        load_run(copy)


def test_unreadable_mesh_and_missing_volume(copy):
    (copy / view_mesh_name(0)).write_text("not a ply")
    (copy / VOLUME).unlink()
    run = load_run(copy)  # meshes are read lazily
    with pytest.raises(RunDirError, match="cannot read mesh .*view_000.ply"):
        run.mesh_at(0)
    assert not run.has_volume
    with pytest.raises(RunDirError, match="no saved volume"):
        run.load_volume()


def test_runs_without_the_object_mesh_load_and_stray_counts_are_checked(copy):
    run = load_run(copy)  # written like a run from before object_mesh.ply and the stray counts
    assert not run.has_object_mesh and "stray_components" not in run.summary
    with pytest.raises(RunDirError, match="object_mesh.ply"):
        run.object_mesh()
    _edit(copy / SUMMARY, lambda s: s.update(stray_components=None, stray_vertices=12, hole_filled_islands=0))
    assert load_run(copy).summary["stray_vertices"] == 12
    _edit(copy / SUMMARY, lambda s: s.update(stray_vertices=-1))
    with pytest.raises(RunDirError, match="'stray_vertices' must be a count"):
        load_run(copy)
