"""Decimated copies of a scene's heaviest *visual* meshes, for fast CPU rendering.

On this CPU (Mesa llvmpipe) a LIBERO frame costs far more than a physics step, and most of
it is rasterising ~300k mesh faces of scanned objects and the robot's CAD meshes.
:func:`simplify_visual_meshes` takes a scene's MJCF XML string (robosuite's
``set_xml_processor`` hook) and returns one whose heavy visual meshes point at decimated
copies; nothing that physics sees changes.

What is replaced (criteria, all required):

- the ``<mesh>`` asset has a ``file`` (absolute path, ``.obj``, ``.stl`` or ``.msh``) with at
  least :data:`MIN_FACES` faces;
- every geom that uses it is visual-only: ``type="mesh"``, ``contype=0`` and ``conaffinity=0``
  (resolved through ``<default>`` classes and ``childclass``, MuJoCo's defaults 1/1 otherwise),
  not named in a ``<contact><pair>``, and adds nothing to its body's inertia (group outside
  the compiler's ``inertiagrouprange``, or zero mass/density, or a body with an explicit
  ``<inertial>`` under ``inertiafromgeom="auto"``, or a static world geom). robosuite and
  LIBERO mark visual geoms ``contype="0" conaffinity="0" group="1"`` with
  ``inertiagrouprange="0 0"``;
- the scene has no rangefinder sensor (rays hit visual geoms too): otherwise nothing changes.

How: vertices are welded by position (and by texture coordinate where a geom's material has a
texture, so UV seams stay seams), then ``fast_simplification`` (quadric edge collapse) keeps
:data:`TARGET_RATIO` of the faces, at least :data:`MIN_KEEP`. With texture coordinates the
open borders are preserved (a UV seam is a border: collapsing one side only would open a
crack), so seam-rich textured meshes keep more faces. The collapses are replayed
(``fast_simplification.replay_simplification``) so every kept vertex is an original vertex
with its original position, texture coordinate and (``.msh`` sources, which carry them)
averaged original normal; OBJ/STL normals are left to MuJoCo, which computes them keeping
sharp edges. Copies keep the source's format (``.msh`` stays MuJoCo's legacy binary mesh,
``.obj`` stays OBJ, ``.stl`` stays binary STL), so texture-coordinate conventions are
unchanged. libero_spatial task 0: 293k rendered visual faces -> 57k; libero_object task 0:
309k -> 66k.

Copies are made once into ``$ROBUSTVLA_CACHE/fast_visuals/<version>-r<ratio>-m<min_faces>/``
(default ``~/.cache/robustvla``), named by the SHA-256 of the source file's content, written
to a temporary file, checked to compile in MuJoCo, then moved into place with
:func:`os.replace` (safe for concurrent processes). Visuals are a recorded setting of every
dataset, training run and evaluation: record :func:`settings`.

Example:
    >>> from robustvla.envs.fast_visuals import FAST_VISUALS_VERSION, TARGET_RATIO, settings
    >>> settings()["version"] == FAST_VISUALS_VERSION, TARGET_RATIO
    (True, 0.1)
"""

from __future__ import annotations

import hashlib
import logging
import os
import struct
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robustvla.envs.libero_setup import cache_root

log = logging.getLogger(__name__)

FAST_VISUALS_VERSION = "fv1"
"""Version of the decimation recipe; part of the cache path and of every recorded setting."""
TARGET_RATIO = 0.1
"""Fraction of a replaced mesh's faces that is kept (about 5x fewer faces over a whole scene)."""
MIN_FACES = 2000
"""Meshes with fewer faces are left alone."""
MIN_KEEP = 1000
"""A replaced mesh keeps at least this many faces (thin parts such as plates break below);
like :data:`MIN_GAIN` it is part of the recipe that :data:`FAST_VISUALS_VERSION` names."""
MIN_GAIN = 0.9
"""A copy is used only if it has at most this fraction of the source's faces."""
MESH_FORMATS = (".obj", ".stl", ".msh")

_MJ_GEOM_DEFAULTS = {"contype": "1", "conaffinity": "1", "group": "0", "type": "sphere"}


def settings(ratio: float = TARGET_RATIO, min_faces: int = MIN_FACES) -> dict:
    """The fast-visuals setting to record with a dataset, training run or evaluation."""
    return {"version": FAST_VISUALS_VERSION, "target_ratio": float(ratio), "min_faces": int(min_faces), "min_keep": MIN_KEEP}


def _cache_root() -> Path:
    """``<package cache>/fast_visuals`` (:func:`robustvla.envs.libero_setup.cache_root`)."""
    return cache_root() / "fast_visuals"


def cache_dir(ratio: float = TARGET_RATIO, min_faces: int = MIN_FACES) -> Path:
    """Folder of the decimated copies for this version, ratio and face threshold."""
    return _cache_root() / f"{FAST_VISUALS_VERSION}-r{ratio:g}-m{int(min_faces)}"


# ---------------------------------------------------------------------------- mesh files
@dataclass
class Mesh:
    """Triangle mesh with per-vertex arrays: vertices (n, 3), faces (m, 3), optional uv (n, 2)."""

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None = None
    normals: np.ndarray | None = None


def read_msh(path: str | os.PathLike) -> Mesh:
    """MuJoCo's legacy binary mesh: int32 counts (nvertex, nnormal, ntexcoord, nface), then float32
    vertices, normals, texcoords and int32 faces."""
    data = Path(path).read_bytes()
    nv, nn, nt, nf = struct.unpack_from("<4i", data, 0)
    off = 16
    arrays = []
    for count, width, dtype in ((nv, 3, "<f4"), (nn, 3, "<f4"), (nt, 2, "<f4"), (nf, 3, "<i4")):
        arrays.append(np.frombuffer(data, dtype=dtype, count=count * width, offset=off).reshape(count, width))
        off += 4 * count * width
    if off != len(data):
        raise ValueError(f"{path}: not a MuJoCo .msh file ({len(data)} bytes, expected {off})")
    v, n, t, f = arrays
    return Mesh(v.astype(np.float64), f.astype(np.int64), t.astype(np.float64) if nt else None, n.astype(np.float64) if nn else None)


def write_msh(path: str | os.PathLike, mesh: Mesh) -> None:
    nv, nf = len(mesh.vertices), len(mesh.faces)
    nt = nv if mesh.uv is not None else 0
    nn = nv if mesh.normals is not None else 0
    parts = [struct.pack("<4i", nv, nn, nt, nf), np.asarray(mesh.vertices, "<f4").tobytes()]
    if nn:
        parts.append(np.asarray(mesh.normals, "<f4").tobytes())
    if nt:
        parts.append(np.asarray(mesh.uv, "<f4").tobytes())
    parts.append(np.asarray(mesh.faces, "<i4").tobytes())
    Path(path).write_bytes(b"".join(parts))


def read_obj(path: str | os.PathLike) -> Mesh:
    """Wavefront OBJ (``v``, ``vt``, ``vn``, ``f`` with polygons fanned into triangles): one
    vertex per distinct (position, texcoord) corner; materials, groups and normals are ignored."""
    pos, tex, corners = [], [], []
    for line in Path(path).read_text(errors="replace").splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v":
            pos.append([float(x) for x in parts[1:4]])
        elif parts[0] == "vt":
            tex.append([float(x) for x in parts[1:3]] + [0.0] * (2 - len(parts[1:3])))
        elif parts[0] == "f":
            poly = []
            for ref in parts[1:]:
                idx = ref.split("/")
                vi = int(idx[0])
                vi = vi - 1 if vi > 0 else len(pos) + vi
                ti = -1
                if len(idx) > 1 and idx[1]:
                    ti = int(idx[1])
                    ti = ti - 1 if ti > 0 else len(tex) + ti
                poly.append((vi, ti))
            for k in range(1, len(poly) - 1):
                corners.extend((poly[0], poly[k], poly[k + 1]))
    if not corners:
        raise ValueError(f"{path}: no faces")
    c = np.asarray(corners, dtype=np.int64)
    has_uv = bool(tex) and bool((c[:, 1] >= 0).all())
    key = c if has_uv else c[:, :1]
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    vertices = np.asarray(pos, dtype=np.float64)[uniq[:, 0]]
    uv = np.asarray(tex, dtype=np.float64)[uniq[:, 1]] if has_uv else None
    return Mesh(vertices, inv.reshape(-1, 3), uv)


def write_obj(path: str | os.PathLike, mesh: Mesh) -> None:
    lines = [f"# robustvla fast_visuals {FAST_VISUALS_VERSION}"]
    lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in mesh.vertices]
    f1 = np.asarray(mesh.faces) + 1
    if mesh.uv is not None:
        lines += [f"vt {u:.9g} {v:.9g}" for u, v in mesh.uv]
        lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in f1]
    else:
        lines += [f"f {a} {b} {c}" for a, b, c in f1]
    Path(path).write_text("\n".join(lines) + "\n")


def read_stl(path: str | os.PathLike) -> Mesh:
    import trimesh

    tm = trimesh.load_mesh(str(path), process=False)
    return Mesh(np.asarray(tm.vertices, dtype=np.float64), np.asarray(tm.faces, dtype=np.int64))


def write_stl(path: str | os.PathLike, mesh: Mesh) -> None:
    tri = np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces)]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-30)
    rec = np.zeros(len(tri), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    rec["n"], rec["v"] = normals, tri
    header = f"robustvla fast_visuals {FAST_VISUALS_VERSION}".encode().ljust(80, b" ")
    Path(path).write_bytes(header + struct.pack("<I", len(tri)) + rec.tobytes())


_READERS = {".msh": read_msh, ".obj": read_obj, ".stl": read_stl}
_WRITERS = {".msh": write_msh, ".obj": write_obj, ".stl": write_stl}


def read_mesh(path: str | os.PathLike) -> Mesh:
    return _READERS[Path(path).suffix.lower()](path)


def write_mesh(path: str | os.PathLike, mesh: Mesh, fmt: str | None = None) -> None:
    _WRITERS[(fmt or Path(path).suffix).lower()](path, mesh)


# ---------------------------------------------------------------------------- decimation
def decimate(mesh: Mesh, ratio: float = TARGET_RATIO, keep_uv: bool = True, min_keep: int = MIN_KEEP) -> Mesh:
    """Keep about ``ratio`` of the faces (at least ``min_keep``); kept vertices are original ones (position and uv).

    Vertices are welded by position (and uv when ``keep_uv``), degenerate faces dropped, then
    ``fast_simplification.simplify``; with texture coordinates open borders are preserved (a
    UV seam is a border: collapsing one side only would open a crack). The collapses are
    replayed to map every output vertex to the original vertex it stands for; it keeps that
    vertex's texture coordinate and (when the source has normals) its averaged normal."""
    import fast_simplification

    keep_uv = keep_uv and mesh.uv is not None and len(mesh.uv) == len(mesh.vertices)
    key = np.hstack([mesh.vertices, mesh.uv]) if keep_uv else mesh.vertices
    uniq, inv = np.unique(np.asarray(key, dtype=np.float64), axis=0, return_inverse=True)
    faces = inv.reshape(-1)[np.asarray(mesh.faces).reshape(-1)].reshape(-1, 3)
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    # drop vertices no face uses (replay_simplification needs none)
    used, faces = np.unique(faces, return_inverse=True)
    faces = faces.reshape(-1, 3).astype(np.int32)
    points, uv = uniq[used, :3], (uniq[used, 3:5] if keep_uv else None)
    normals = None
    if mesh.normals is not None and len(mesh.normals) == len(mesh.vertices):  # average the corners' normals of every welded vertex
        acc = np.zeros((len(uniq), 3))
        np.add.at(acc, inv.reshape(-1), np.asarray(mesh.normals, dtype=np.float64))
        normals = acc[used]
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        normals = np.where(length > 1e-12, normals / np.maximum(length, 1e-12), [0.0, 0.0, 1.0])
    target = max(min_keep, int(round(len(faces) * ratio)))
    _, _, collapses = fast_simplification.simplify(
        points, faces, target_count=target, preserve_border=keep_uv, return_collapses=True
    )
    _, new_faces, mapping = fast_simplification.replay_simplification(points.astype(np.float32), faces, collapses)
    alive = np.ones(len(points), dtype=bool)
    if len(collapses):
        alive[np.asarray(collapses)[:, 1]] = False
    source = np.full(int(mapping.max()) + 1, -1, dtype=np.int64)
    source[mapping[alive]] = np.nonzero(alive)[0]
    if (source < 0).any():  # should not happen; fall back to any original vertex of the group
        missing = source < 0
        first = np.full(len(source), -1, dtype=np.int64)
        first[mapping[::-1]] = np.arange(len(mapping))[::-1]
        source[missing] = first[missing]
    new_faces = np.asarray(new_faces, dtype=np.int64).reshape(-1, 3)
    return Mesh(points[source], new_faces, uv[source] if keep_uv else None, None if normals is None else normals[source])


def _file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


_DIGESTS: dict[tuple[str, int, int], str] = {}


def _digest_index() -> Path:
    """Folder of the digests of mesh files already hashed on this machine, one small file per
    (path, size, mtime): hashing LIBERO's mesh files (hundreds of MB) took about 20 s in every
    fresh process that built a scene."""
    return _cache_root() / "digests"


def _digest_cached(path: Path) -> str:
    """sha256 of ``path``'s content, remembered per (path, size, mtime) in this process and on disk.
    The path is made absolute without resolving links: ``resolve`` costs a filesystem call per path
    component, and each scene looks up over a hundred meshes (a linked path is only a cache miss)."""
    st = path.stat()
    key = (os.path.abspath(path), st.st_size, st.st_mtime_ns)
    if key in _DIGESTS:
        return _DIGESTS[key]
    entry = _digest_index() / f"{hashlib.sha256(repr(key).encode()).hexdigest()[:32]}.sha256"
    try:
        digest = entry.read_text().strip()
    except OSError:
        digest = ""
    if len(digest) != 64:  # missing, or a torn write: hash it again
        digest = _file_digest(path)
        entry.parent.mkdir(parents=True, exist_ok=True)
        tmp = entry.with_name(f".{entry.name}.{os.getpid()}")
        tmp.write_text(digest + "\n")
        os.replace(tmp, entry)  # whole or not at all: processes racing write the same content
    _DIGESTS[key] = digest
    return digest


def _compiles(path: Path) -> bool:
    import mujoco

    xml = (
        f'<mujoco><asset><mesh name="m" file="{path}"/></asset><worldbody>'
        '<geom type="mesh" mesh="m" contype="0" conaffinity="0" group="1"/></worldbody></mujoco>'
    )
    try:
        mujoco.MjModel.from_xml_string(xml)
        return True
    except Exception as err:  # noqa: BLE001 - any compile failure means: do not use the copy
        log.warning("fast_visuals: decimated %s does not compile (%s); keeping the original", path.name, err)
        return False


def decimated_copy(
    src: str | os.PathLike, keep_uv: bool, ratio: float = TARGET_RATIO, min_faces: int = MIN_FACES
) -> Path | None:
    """Path of the cached decimated copy of mesh file ``src`` (made now if missing), or ``None``
    when the mesh is left alone (under ``min_faces`` faces, too little gain, unreadable)."""
    src = Path(src)
    ext = src.suffix.lower()
    if ext not in MESH_FORMATS or not src.is_file():
        return None
    folder = cache_dir(ratio, min_faces)
    stem = f"{_digest_cached(src)[:24]}-{'uv' if keep_uv else 'nouv'}"
    out, skip = folder / f"{stem}{ext}", folder / f"{stem}.skip"
    if out.is_file():
        return out
    if skip.is_file():
        return None
    folder.mkdir(parents=True, exist_ok=True)
    reason = None
    try:
        mesh = read_mesh(src)
    except Exception as err:  # noqa: BLE001
        mesh, reason = None, f"unreadable: {err}"
    if mesh is not None and len(mesh.faces) < min_faces:
        mesh, reason = None, f"{len(mesh.faces)} faces < {min_faces}"
    if mesh is not None:
        try:
            small = decimate(mesh, ratio, keep_uv=keep_uv)
        except Exception as err:  # noqa: BLE001 - a mesh the decimator cannot take stays as it is
            small, reason = None, f"decimation failed: {err}"
        if small is None:
            pass
        elif len(small.faces) > MIN_GAIN * len(mesh.faces):
            reason = f"only {len(mesh.faces)} -> {len(small.faces)} faces"
        else:
            fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{stem}.", suffix=ext)
            os.close(fd)
            try:
                write_mesh(tmp, small, ext)
                if _compiles(Path(tmp)):
                    os.replace(tmp, out)
                    log.info("fast_visuals: %s %d -> %d faces", src.name, len(mesh.faces), len(small.faces))
                    return out
                reason = "does not compile"
            finally:
                if os.path.exists(tmp):
                    os.unlink(tmp)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{stem}.", suffix=".skip")
    with os.fdopen(fd, "w") as f:
        f.write(f"{src}\n{reason}\n")
    os.replace(tmp, skip)
    return None


# ---------------------------------------------------------------------------- MJCF analysis
def _default_classes(root: ET.Element) -> dict[str, dict[str, dict[str, str]]]:
    """class name -> element tag -> attributes, with inheritance resolved (top class "main")."""
    classes: dict[str, dict[str, dict[str, str]]] = {}

    def visit(el: ET.Element, inherited: dict[str, dict[str, str]], name: str) -> None:
        own = {tag: dict(attrs) for tag, attrs in inherited.items()}
        for child in el:
            if child.tag != "default":
                own.setdefault(child.tag, {}).update(child.attrib)
        classes[name] = own
        for child in el:
            if child.tag == "default":
                visit(child, own, child.get("class", name))

    for top in root.findall("default"):
        visit(top, {}, top.get("class", "main"))
    classes.setdefault("main", {})
    return classes


@dataclass
class _GeomView:
    element: ET.Element
    attrs: dict[str, str]  # resolved: explicit > default class > MuJoCo default
    body: ET.Element | None  # None for worldbody geoms
    body_has_inertial: bool


def _geoms(root: ET.Element) -> list[_GeomView]:
    classes = _default_classes(root)
    parents = {child: parent for parent in root.iter() for child in parent}
    out = []
    for worldbody in root.findall("worldbody"):
        for geom in worldbody.iter("geom"):
            cls, body, node = geom.get("class"), None, parents.get(geom)
            while node is not None and node is not worldbody:
                if cls is None and node.get("childclass"):
                    cls = node.get("childclass")
                if body is None and node.tag == "body":
                    body = node
                node = parents.get(node)
            attrs = dict(_MJ_GEOM_DEFAULTS)
            attrs.update(classes.get(cls or "main", classes["main"]).get("geom", {}))
            attrs.update(geom.attrib)
            out.append(_GeomView(geom, attrs, body, body is not None and body.find("inertial") is not None))
    return out


def _float(text: str | None, default: float) -> float:
    try:
        return float(text) if text is not None else default
    except ValueError:
        return default


def visual_only_meshes(xml_root: ET.Element) -> dict[str, bool]:
    """Names of the file ``<mesh>`` assets used only by visual geoms -> whether texture
    coordinates matter (a user geom's material has a texture). Empty when the scene has a
    rangefinder sensor."""
    root = xml_root
    if root.find("sensor/rangefinder") is not None:
        return {}
    compiler = root.find("compiler")
    comp = compiler.attrib if compiler is not None else {}
    lo, hi = (int(x) for x in comp.get("inertiagrouprange", "0 5").split())
    from_geom = comp.get("inertiafromgeom", "auto").lower()
    paired = {p.get(k) for p in root.findall("contact/pair") for k in ("geom1", "geom2")}
    textured = {m.get("name") for m in root.findall("asset/material") if m.get("texture")}
    classes = _default_classes(root)
    if textured and any("texture" in tags.get("material", {}) for tags in classes.values()):
        textured = None  # material defaults carry textures: treat every material as textured
    meshes = {m.get("name"): m for m in root.findall("asset/mesh") if m.get("name") and m.get("file")}
    ok = {name: True for name in meshes}
    keep_uv = {name: False for name in meshes}
    users: dict[str, int] = {name: 0 for name in meshes}
    for g in _geoms(root):
        name = g.attrs.get("mesh")
        if name not in meshes:
            continue
        users[name] += 1
        a = g.attrs
        visual = (
            a.get("type") == "mesh"
            and int(_float(a.get("contype"), 1)) == 0
            and int(_float(a.get("conaffinity"), 1)) == 0
            and not (a.get("name") and a.get("name") in paired)
        )
        group = int(_float(a.get("group"), 0))
        no_mass = (
            g.body is None
            or from_geom == "false"
            or not lo <= group <= hi
            or (from_geom == "auto" and g.body_has_inertial)
            or ("mass" in a and _float(a["mass"], 1.0) == 0.0)
            or ("mass" not in a and "density" in a and _float(a["density"], 1.0) == 0.0)
        )
        if not (visual and no_mass):
            ok[name] = False
        mat = a.get("material")
        if mat and (textured is None or mat in textured):
            keep_uv[name] = True
    # any other element that references a mesh (sites, flex, plugins...) keeps it as it is
    for el in root.iter():
        if el.tag not in ("geom", "mesh") and el.get("mesh") in ok:
            ok[el.get("mesh")] = False
    for name in meshes:
        if users[name] == 0:
            keep_uv[name] = True  # unused: nothing to decide from, stay faithful
    return {name: keep_uv[name] for name in meshes if ok[name]}


def simplify_visual_meshes(xml: str, ratio: float = TARGET_RATIO, min_faces: int = MIN_FACES) -> str:
    """The MJCF ``xml`` with every heavy visual-only mesh file swapped for a decimated copy.

    See the module docstring for the criteria; physics (collision geoms, masses, inertias,
    contacts) is unchanged. Usable as robosuite's ``env.set_xml_processor`` hook."""
    root = ET.fromstring(xml)
    plan = visual_only_meshes(root)
    if not plan:
        return xml
    replaced = 0
    for mesh in root.findall("asset/mesh"):
        name = mesh.get("name")
        if name not in plan:
            continue
        src = Path(mesh.get("file"))
        if not src.is_absolute():
            continue  # relative to meshdir/assetdir: left alone
        copy = decimated_copy(src, keep_uv=plan[name], ratio=ratio, min_faces=min_faces)
        if copy is not None:
            mesh.set("file", str(copy))
            replaced += 1
    if not replaced:
        return xml
    log.debug("fast_visuals: %d meshes replaced", replaced)
    return ET.tostring(root, encoding="unicode")


__all__ = [
    "FAST_VISUALS_VERSION",
    "MIN_FACES",
    "TARGET_RATIO",
    "cache_dir",
    "decimate",
    "decimated_copy",
    "settings",
    "simplify_visual_meshes",
    "visual_only_meshes",
]
