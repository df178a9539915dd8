"""A MuJoCo model as a viser scene: handles built once, then only body poses assigned.

Every body with a visible geom becomes a frame node ``/bodies/<name>`` placed at the body's world
pose; its geoms are children at their local poses (``geom_pos``/``geom_quat``), so a frame of
motion is applied by assigning ``position`` and ``wxyz`` of the body frames and nothing else.
Geoms are drawn as viser primitives by type: boxes, spheres, ellipsoids, cylinders, capsules (a
cylinder and two spheres), planes (a thin box) and meshes; height fields are skipped.

Two layers exist. The public layer leaves out every geom in ``PRIVILEGED_GROUP`` or above (the
arm scene puts each base's hidden colour there). The researcher layer adds those geoms and a
gold outline and a "target" label on each highlighted body that the public layer also draws
(of the world's ``highlight()``: the target block; the hint bodies are drawn only here
anyway). A layer is fixed when the bridge is built; the two never share a viser server, so a
public viewer cannot receive a privileged node.

Copyright (c) 2026 the askloop authors. Original work, MIT licence.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Literal, TypedDict

import mujoco
import numpy as np
import viser

PRIVILEGED_GROUP = 3
"""Geoms in this MuJoCo group or above are shown only in the researcher layer."""
HIGHLIGHT_RGB = (255, 200, 0)
PLANE_EXTENT = 2.0  # metres, for planes MuJoCo draws infinite (size 0)
Layer = Literal["public", "researcher"]


def body_names(model: mujoco.MjModel) -> list[str]:
    return [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or f"body_{b}" for b in range(model.nbody)]


class SceneBridge:
    """One layer of one MuJoCo model in one viser scene."""

    def __init__(
        self,
        scene: viser.SceneApi,
        model: mujoco.MjModel,
        poses: np.ndarray,
        *,
        layer: Layer = "public",
        highlight: Iterable[str] = (),
    ) -> None:
        self.layer = layer
        names = body_names(model)
        shown = [g for g in range(model.ngeom) if self._shows(model, g)]
        bodies = sorted({int(model.geom_bodyid[g]) for g in shown})
        self._frames: dict[int, viser.FrameHandle] = {}
        for b in bodies:
            self._frames[b] = scene.add_frame(
                f"/bodies/{names[b]}", show_axes=False, position=poses[b, :3], wxyz=poses[b, 3:]
            )
        for g in shown:
            _add_geom(scene, model, g, f"/bodies/{names[int(model.geom_bodyid[g])]}")
        if layer == "researcher":
            for name in highlight:
                b = names.index(name) if name in names else -1
                public = [g for g in shown if model.geom_bodyid[g] == b and model.geom_group[g] < PRIVILEGED_GROUP]
                if public:  # a body drawn only in this layer (a base's colour hint) is its own highlight
                    _add_highlight(scene, model, public, f"/bodies/{name}")
        self._ids = np.array(bodies, dtype=np.int64)
        self._last = poses[self._ids].astype(np.float32).copy()

    @property
    def node_names(self) -> list[str]:
        return [frame.name for frame in self._frames.values()]

    def _shows(self, model: mujoco.MjModel, g: int) -> bool:
        drawable = int(model.geom_type[g]) != mujoco.mjtGeom.mjGEOM_HFIELD and model.geom_rgba[g, 3] > 0
        return drawable and (self.layer == "researcher" or int(model.geom_group[g]) < PRIVILEGED_GROUP)

    def assign(self, poses: np.ndarray) -> int:
        """Give every body frame whose pose changed its pose from ``poses`` (nbody, 7); returns how many."""
        new = poses[self._ids]
        changed = np.flatnonzero(np.any(np.abs(new - self._last) > 1e-6, axis=1))
        for i in changed:
            frame = self._frames[int(self._ids[i])]
            frame.position = new[i, :3]
            frame.wxyz = new[i, 3:]
        self._last[changed] = new[changed]
        return len(changed)


def _rgb(rgba: np.ndarray) -> tuple[tuple[int, int, int], float | None]:
    color = tuple(round(float(c) * 255) for c in rgba[:3])
    return color, (float(rgba[3]) if rgba[3] < 1 else None)  # type: ignore[return-value]


class _Pose(TypedDict):
    position: np.ndarray
    wxyz: np.ndarray


class _Look(TypedDict):
    color: tuple[int, int, int]
    opacity: float | None


def _add_geom(scene: viser.SceneApi, model: mujoco.MjModel, g: int, parent: str) -> None:
    kind = int(model.geom_type[g])
    size = model.geom_size[g]
    rgba = model.mat_rgba[model.geom_matid[g]] if model.geom_matid[g] >= 0 else model.geom_rgba[g]
    color, opacity = _rgb(rgba)
    name = f"{parent}/geom_{g}"
    pose = _Pose(position=model.geom_pos[g], wxyz=model.geom_quat[g])
    look = _Look(color=color, opacity=opacity)
    G = mujoco.mjtGeom
    if kind == G.mjGEOM_BOX:
        scene.add_box(name, dimensions=2 * size, **look, **pose)
    elif kind == G.mjGEOM_PLANE:
        width, depth = (2 * float(s) if s > 0 else PLANE_EXTENT for s in size[:2])
        scene.add_box(name, dimensions=(width, depth, 0.001), **look, **pose)
    elif kind == G.mjGEOM_SPHERE:
        scene.add_icosphere(name, radius=float(size[0]), **look, **pose)
    elif kind == G.mjGEOM_ELLIPSOID:
        scene.add_icosphere(name, radius=1.0, scale=(float(size[0]), float(size[1]), float(size[2])), **look, **pose)
    elif kind == G.mjGEOM_CYLINDER:
        scene.add_cylinder(name, radius=float(size[0]), height=float(2 * size[1]), **look, **pose)
    elif kind == G.mjGEOM_CAPSULE:
        scene.add_frame(name, show_axes=False, **pose)
        scene.add_cylinder(f"{name}/body", radius=float(size[0]), height=float(2 * size[1]), **look)
        for end, z in (("top", size[1]), ("bottom", -size[1])):
            scene.add_icosphere(f"{name}/{end}", radius=float(size[0]), position=(0.0, 0.0, float(z)), **look)
    elif kind == G.mjGEOM_MESH:
        mesh = int(model.geom_dataid[g])
        v0, nv = int(model.mesh_vertadr[mesh]), int(model.mesh_vertnum[mesh])
        f0, nf = int(model.mesh_faceadr[mesh]), int(model.mesh_facenum[mesh])
        scene.add_mesh_simple(
            name, vertices=model.mesh_vert[v0 : v0 + nv], faces=model.mesh_face[f0 : f0 + nf], **look, **pose
        )


def _add_highlight(scene: viser.SceneApi, model: mujoco.MjModel, geoms: list[int], parent: str) -> None:
    """A gold wireframe box around a body's geoms and a label above it."""
    reach = max(float(np.linalg.norm(model.geom_pos[g])) + float(model.geom_aabb[g, 3:].max()) for g in geoms)
    side = 2 * reach + 0.012
    scene.add_box(f"{parent}/highlight", color=HIGHLIGHT_RGB, dimensions=(side, side, side), wireframe=True)
    scene.add_label(f"{parent}/highlight_label", "target", position=(0.0, 0.0, reach + 0.04), anchor="bottom-center")
