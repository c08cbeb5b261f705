"""A folder of the user's meshes loads; files that cannot be used are skipped with a reason naming them."""

from __future__ import annotations

import logging

import gymnasium as gym
import numpy as np
import pytest
import trimesh

from genh2r_plugin.scenes import make_scene
from genh2r_plugin.scenes.objects.user_meshes import USER_ID_BASE, MeshFolderError, load_mesh_folder


@pytest.fixture(scope="module")
def mesh_folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("meshes")
    trimesh.creation.box(extents=[2.0, 1.0, 0.5]).export(root / "a_box_in_metres_too_big.obj")
    trimesh.creation.icosphere(radius=0.004).export(root / "b_tiny_sphere.glb")
    trimesh.creation.cylinder(radius=20, height=80).export(root / "c_can_in_mm.stl")
    trimesh.creation.torus(major_radius=0.05, minor_radius=0.015).export(root / "d_ring.ply")
    (root / "e_empty.obj").write_bytes(b"")
    (root / "f_garbage.stl").write_bytes(np.random.default_rng(0).bytes(3000))
    bad = trimesh.creation.box()
    verts = bad.vertices.copy()
    verts[0] = np.nan
    trimesh.Trimesh(verts, bad.faces, process=False).export(root / "g_nan.ply")
    flat = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], process=False)
    flat.export(root / "h_flat_triangle.obj")
    (root / "notes.txt").write_text("not a mesh")
    return root


def test_usable_meshes_load_rescaled_and_bad_ones_are_skipped_with_reasons(mesh_folder, caplog):
    load_mesh_folder.cache_clear()
    with caplog.at_level(logging.WARNING):
        usable, skipped = load_mesh_folder(str(mesh_folder))
    assert [m.path.rsplit("/", 1)[-1] for m in usable] == [
        "a_box_in_metres_too_big.obj",
        "b_tiny_sphere.glb",
        "c_can_in_mm.stl",
        "d_ring.ply",
    ]
    assert [m.object_id for m in usable] == [USER_ID_BASE + i for i in range(4)]
    for m in usable:
        assert m.mesh.is_watertight
        assert 0.03 <= m.mesh.extents.max() <= 0.30 and m.mesh.extents.min() <= 0.07 + 1e-9
    reasons = {s.path.rsplit("/", 1)[-1]: s.reason for s in skipped}
    assert set(reasons) == {"e_empty.obj", "f_garbage.stl", "g_nan.ply", "h_flat_triangle.obj"}
    assert reasons["e_empty.obj"] == "empty file"
    for name in reasons:  # every skip is logged with the file's path
        assert any(name in rec.getMessage() for rec in caplog.records)


def test_scenes_and_the_env_use_the_folder(mesh_folder):
    spec = make_scene("t0_test", 3, object_source=str(mesh_folder))
    assert spec.object_source == str(mesh_folder) and spec.object_id >= USER_ID_BASE
    assert spec == make_scene("t0_test", 3, object_source=str(mesh_folder))
    env = gym.make("GenH2R-Handover-v0", split="t0_test", object_source=str(mesh_folder))
    obs, _ = env.reset(options={"scene_index": 3})
    assert env.unwrapped.scene_specs[0].object_id == spec.object_id
    env.step(np.zeros(7, np.float32))
    env.close()


def test_a_folder_without_usable_meshes_is_a_clear_error(tmp_path):
    (tmp_path / "x.obj").write_bytes(b"")
    with pytest.raises(MeshFolderError, match="(?s)no usable mesh.*x.obj: empty file"):
        load_mesh_folder(str(tmp_path))
    with pytest.raises(MeshFolderError, match="is not a folder"):
        load_mesh_folder(str(tmp_path / "missing"))


@pytest.mark.slow  # a minute or more: the full suite runs it (README), the inner loop not
def test_extreme_meshes_are_repaired_or_skipped_with_a_logged_reason_naming_the_file(tmp_path, caplog):
    trimesh.creation.box(extents=[100.0, 60.0, 40.0]).export(tmp_path / "a_100_metres.obj")
    trimesh.creation.icosphere(radius=0.0005).export(tmp_path / "b_1_millimetre.stl")
    huge = trimesh.creation.torus(0.05, 0.02, major_sections=1000, minor_sections=1000)  # 2M faces
    assert len(huge.faces) >= 2_000_000
    huge.export(tmp_path / "c_two_million_faces.ply")
    fin = trimesh.creation.box(extents=[0.1, 0.05, 0.05])
    v = np.vstack([fin.vertices, [[0.2, 0.2, 0.2]]])
    f = np.vstack([fin.faces, [[0, 1, len(v) - 1]]])  # a triangle hanging off an edge: non-manifold
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "d_non_manifold.obj")
    two = trimesh.util.concatenate(
        [trimesh.creation.box(extents=[0.05] * 3), trimesh.creation.box(extents=[0.05] * 3)]
    )  # the same box twice: coincident faces, zero thickness between them
    two.export(tmp_path / "e_doubled_box.obj")
    caplog.set_level("INFO")
    usable, skipped = load_mesh_folder.__wrapped__(str(tmp_path))
    names = {m.path.rsplit("/", 1)[-1]: m for m in usable}
    reasons = {s.path.rsplit("/", 1)[-1]: s.reason for s in skipped}
    assert set(names) | set(reasons) == {
        "a_100_metres.obj",
        "b_1_millimetre.stl",
        "c_two_million_faces.ply",
        "d_non_manifold.obj",
        "e_doubled_box.obj",
    }  # every file is accounted for
    assert {"a_100_metres.obj", "b_1_millimetre.stl", "c_two_million_faces.ply"} <= set(names)
    for m in names.values():  # whatever the file's units, a hand-held object
        assert 0.03 <= float(m.mesh.extents.max()) <= 0.25 and m.mesh.is_watertight
    assert len(names["c_two_million_faces.ply"].mesh.faces) <= 20_000
    log = caplog.text
    assert "c_two_million_faces.ply: " in log and "decimated" in log
    assert "a_100_metres.obj: " in log and "rescaled x" in log
    for name, reason in reasons.items():
        assert f"skipping mesh {tmp_path / name}: {reason}" in log
