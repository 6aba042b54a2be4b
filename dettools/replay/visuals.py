"""The hand's and block's visual geometry, read from the MuJoCo model, for the replay's
foxglove.SceneUpdate (messages.encode_scene): the transforms alone show Foxglove's 3D panel
coordinate axes only.

Each body's shapes are given in that body's frame, the frame the replay's transforms move, so
Foxglove draws them frame-locked and one message at the start of the log serves the whole replay.

What is drawn is what MuJoCo's viewer draws by default (geom groups 0-2): the MJCF gives every
hand part a visual mesh (group 1, contype 0) and a simpler collision twin (group 4), which would
double the shapes. Approximations: a capsule is drawn as the cylinder that encloses it, an
ellipsoid as a scaled sphere; a textured box gets each face the median colour of its texture
face (the block's letters are not drawn).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

VISIBLE_GROUPS = (0, 1, 2)  # mjvOption's default geomgroup: the groups MuJoCo's viewer shows
_DEFAULT_RGBA = (0.5, 0.5, 0.5, 1.0)  # a geom's rgba when the MJCF gives none: its material's colour counts
# a cube texture's faces, in MuJoCo's order (R, L, U, D, F, B of its gridlayout), as outward normals
# (checked against MuJoCo's own rendering of the block seen along each axis)
_CUBE_FACES = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)


@dataclass(frozen=True)
class Shape:
    """One visual geom, posed in its body's frame."""

    kind: str  # "box", "sphere", "cylinder" or "mesh"
    pos: np.ndarray  # (3,) m, in the body frame
    quat: np.ndarray  # (4,) w, x, y, z, in the body frame
    rgba: tuple  # 0-1
    size: tuple = (0.0, 0.0, 0.0)  # full extents (m) along the geom's x, y, z (not for a mesh)
    vertices: np.ndarray | None = None  # mesh: (n, 3) m, in the geom frame
    faces: np.ndarray | None = None  # mesh: (k, 3) indices into vertices
    colors: np.ndarray | None = None  # mesh: (n, 4) per-vertex rgba, or None for rgba throughout


def body_shapes(model, bodies: list[str]) -> list[tuple[str, list[Shape]]]:
    """(body name, its shapes) for each of `bodies` that has any, in that order."""
    by_body: dict[int, list[int]] = {}
    for g in range(model.ngeom):
        if int(model.geom_group[g]) in VISIBLE_GROUPS:
            by_body.setdefault(int(model.geom_bodyid[g]), []).append(g)
    out = []
    for name in bodies:
        geoms = by_body.get(model.body(name).id, [])
        shapes = [s for g in geoms if not _enclosed(model, g, geoms) and (s := geom_shape(model, g)) is not None]
        if shapes:
            out.append((name, shapes))
    return out


def geom_shape(model, g: int) -> Shape | None:
    """The Shape of geom `g`, or None for a type not drawn (a plane, a height field)."""
    import mujoco

    t, s = int(model.geom_type[g]), model.geom_size[g]
    pose = dict(pos=model.geom_pos[g].copy(), quat=model.geom_quat[g].copy(), rgba=geom_rgba(model, g))
    T = mujoco.mjtGeom
    if t == int(T.mjGEOM_BOX):
        faces = _cube_face_rgba(model, g)
        return _box_mesh(s, faces, pose) if faces is not None else Shape("box", size=tuple(2 * s), **pose)
    if t == int(T.mjGEOM_SPHERE):
        return Shape("sphere", size=(2 * s[0],) * 3, **pose)
    if t == int(T.mjGEOM_ELLIPSOID):
        return Shape("sphere", size=tuple(2 * s), **pose)
    if t == int(T.mjGEOM_CYLINDER):
        return Shape("cylinder", size=(2 * s[0], 2 * s[0], 2 * s[1]), **pose)
    if t == int(T.mjGEOM_CAPSULE):  # the enclosing cylinder: the end caps become flat
        return Shape("cylinder", size=(2 * s[0], 2 * s[0], 2 * (s[1] + s[0])), **pose)
    if t == int(T.mjGEOM_MESH):
        return _mesh(model, int(model.geom_dataid[g]), pose)
    return None


def geom_rgba(model, g: int) -> tuple:
    """The colour MuJoCo draws geom `g` in: its material's unless the geom sets its own."""
    mat = int(model.geom_matid[g])
    rgba = model.geom_rgba[g]
    if mat >= 0 and np.allclose(rgba, _DEFAULT_RGBA):
        rgba = model.mat_rgba[mat]
    return tuple(float(v) for v in rgba)


def _mesh(model, mesh: int, pose: dict) -> Shape:
    # the compiled mesh: MuJoCo recentres it on its centroid and principal axes and moves that
    # offset into geom_pos / geom_quat, so these vertices are in the geom frame
    v0, nv = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
    f0, nf = model.mesh_faceadr[mesh], model.mesh_facenum[mesh]
    verts, faces = model.mesh_vert[v0 : v0 + nv].astype(float), model.mesh_face[f0 : f0 + nf].astype(np.int64)
    return Shape("mesh", vertices=verts, faces=faces, **pose)


def _cube_face_rgba(model, g: int) -> np.ndarray | None:
    """(6, 4) face colours (+x, -x, +y, -y, +z, -z) of a box with a cube texture, else None:
    the block's coloured faces are what show its yaw in the 3D panel."""
    import mujoco

    mat = int(model.geom_matid[g])
    if mat < 0:
        return None
    tex = int(model.mat_texid[mat, int(mujoco.mjtTextureRole.mjTEXROLE_RGB)])
    if tex < 0 or int(model.tex_type[tex]) != int(mujoco.mjtTexture.mjTEXTURE_CUBE):
        return None
    w, h, c = int(model.tex_width[tex]), int(model.tex_height[tex]), int(model.tex_nchannel[tex])
    if h != 6 * w or c < 3:  # a cube texture of one repeated face: no per-face colours to read
        return None
    px = model.tex_data[model.tex_adr[tex] : model.tex_adr[tex] + w * h * c].reshape(6, w * w, c)[..., :3]
    # the median: the face's ground colour, not its letter's
    return np.concatenate([np.median(px, axis=1) / 255.0, np.ones((6, 1))], axis=1) * np.asarray(geom_rgba(model, g))


def _box_mesh(half: np.ndarray, face_rgba: np.ndarray, pose: dict) -> Shape:
    """A box as 12 triangles, four corners of its own per face so that each face has one colour."""
    verts, tris, colors = [], [], []
    for n, rgba in zip(_CUBE_FACES, face_rgba):
        a = np.roll(n, 1)  # two axes spanning the face, a x b = n
        b = np.cross(n, a)
        centre = n * half
        corners = [centre + (su * a + sv * b) * half for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        k = len(verts)
        verts += corners
        tris += [(k, k + 1, k + 2), (k, k + 2, k + 3)]  # counter-clockwise seen from outside
        colors += [rgba] * 4
    return Shape("mesh", vertices=np.array(verts), faces=np.array(tris), colors=np.array(colors), **pose)


def _enclosed(model, g: int, geoms: list[int]) -> bool:
    """A box at the same pose as a bigger box of its body, and so never seen: gymnasium's block
    carries such an inner "object_hidden" box (a texture variant) inside the visible one."""
    import mujoco

    box = int(mujoco.mjtGeom.mjGEOM_BOX)

    def inside(h: int) -> bool:
        same_pose = np.allclose(model.geom_pos[g], model.geom_pos[h]) and np.allclose(model.geom_quat[g], model.geom_quat[h])
        smaller = np.all(model.geom_size[g] <= model.geom_size[h]) and np.any(model.geom_size[g] < model.geom_size[h])
        return h != g and int(model.geom_type[h]) == box and same_pose and bool(smaller)

    return int(model.geom_type[g]) == box and any(inside(h) for h in geoms)
