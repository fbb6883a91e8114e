"""Stable-grasp sets: the result of a planning run, its file format and the run-time query.

A :class:`GraspSet` holds the stable grasps that :func:`genusgrasp.plan` found for one
hand on one object, with their quality, contacts, the run's Table I/II history and the
metadata needed to reuse them safely (hand and object content hashes, scale, config,
seed, library versions).

File format (``.npz``, written atomically, read with ``allow_pickle=False``)
---------------------------------------------------------------------------
===================  ==============  =====================================================
key                  shape / dtype   meaning
===================  ==============  =====================================================
``format``           () str          ``"genusgrasp.GraspSet"``
``format_version``   () int64        :data:`FORMAT_VERSION`
``poses``            (n, size) f8    pose vectors (wrist translation, rotation vector, DoFs)
``qpos``             (n, nq) f8      MuJoCo ``qpos`` of each pose (free wrist + finger joints)
``epsilon``          (n,) f8         exact Ferrari–Canny epsilon (GraspIt's L1 ``QualEpsilon``)
``contact_points``   (n, c, 3) f8    contacts: surface points where the hand's collision
                                     geometry touches the object (m)
``contact_normals``  (n, c, 3) f8    the mesh's inward normal at each
``contact_mask``     (n, c) bool     a real contact (the rest is padding)
``contact_geom``     (n, c) i8       the hand primitive each touches (-1: unknown)
``settle``           (n, 3) f8       physics filter: object displacement (m) and turn
                                     (deg) after the squeeze, fingers touching (NaN:
                                     not checked)
``pulls_held``       (n,) i8         pulls of the hold test held (0-6; -1: not run)
``history``          () str (JSON)   Table I/II figures of the run
``metadata``         () str (JSON)   hand, object, config, seed, versions
``message``          () str          why the set is empty and what to change (else "")
===================  ==============  =====================================================

Nearest-grasp metric
--------------------
For poses ``a`` and ``b`` with wrist translations ``t``, wrist rotations ``R`` and DoFs
``q``::

    d(a, b)^2 = |t_a - t_b|^2 / r^2 + theta(R_a, R_b)^2 + sum_i ((q_a,i - q_b,i) / range_i)^2

with ``r`` the object's max radius (GraspIt's), ``theta`` the geodesic angle between
the two rotations (radians, in [0, pi]) and ``range_i`` the DoF's joint range. One
object radius of wrist travel, one radian of wrist turn and one full joint range each
count as a unit. The query is a jitted brute-force search over the stored pose array;
:func:`metric_features` gives the embedding under which sklearn's ``NearestNeighbors``
with :func:`feature_distance` computes the same distance (the reference in the tests).
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import json
import zipfile
import zlib
from dataclasses import dataclass, field
from functools import cached_property, partial
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from genusgrasp._assets import assets_dir
from genusgrasp._io import atomic_path
from genusgrasp.errors import UserError
from genusgrasp.geometry import quat_angle, rotvec_to_quat
from genusgrasp.hands import pose_to_qpos

FORMAT = "genusgrasp.GraspSet"
FORMAT_VERSION = 2
#: Versions :func:`load_grasps` reads (version 1 files lack the optional keys).
READ_VERSIONS = (1, 2)

_VERSIONED_PACKAGES = (
    "genusgrasp", "jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy", "scipy",
    "scikit-learn", "trimesh", "optax",
)


class GraspFileError(UserError):
    """A grasp file that cannot be read, or that belongs to another hand or object."""


def package_versions() -> dict[str, str]:
    """Return the installed versions of genusgrasp and the packages its results depend on."""
    out = {}
    for name in _VERSIONED_PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


# --------------------------------------------------------------------------- metric


class MetricScales(NamedTuple):
    """Scales of the nearest-grasp metric (see the module docstring)."""

    translation: float  # object max radius in metres
    dof_range: np.ndarray  # (n_dofs,) float64, joint range of each DoF in radians


def metric_features(poses: np.ndarray, scales: MetricScales) -> np.ndarray:
    """Embed poses for the nearest-grasp metric.

    Args:
        poses: (n, size) pose vectors.
        scales: the metric's scales.

    Returns:
        (n, 3 + 4 + n_dofs) features ``[t / r, quat (w >= 0), q / range]``: the
        translation and DoF parts are Euclidean, the quaternion part enters through the
        geodesic angle ``2 arccos |<q_a, q_b>|`` (see :func:`feature_distance`).
    """
    poses = np.asarray(poses, dtype=np.float64)
    quat = np.asarray(rotvec_to_quat(jnp.asarray(poses[:, 3:6]), jnp, positive_w=True),
                      dtype=np.float64)
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    return np.concatenate(
        [poses[:, :3] / float(scales.translation), quat,
         poses[:, 6:] / np.asarray(scales.dof_range, dtype=np.float64)],
        axis=1,
    )


def feature_distance(fa: np.ndarray, fb: np.ndarray) -> float:
    """Distance between two :func:`metric_features` rows (the reference metric, numpy)."""
    theta = float(quat_angle(np.asarray(fa[3:7]), np.asarray(fb[3:7])))
    rest = np.concatenate([fa[:3] - fb[:3], fa[7:] - fb[7:]])
    return float(np.sqrt(np.dot(rest, rest) + theta * theta))


def _embed(poses: jax.Array, inv_scale: jax.Array) -> jax.Array:
    """(..., 7 + n_dofs) features ``[t / r, quat, q / range]`` of pose vectors (jnp)."""
    return jnp.concatenate(
        [poses[..., :3] * inv_scale[:3], rotvec_to_quat(poses[..., 3:6], jnp, positive_w=True),
         poses[..., 6:] * inv_scale[3:]], axis=-1)


def _squared_distances(index_t: jax.Array, feat: jax.Array) -> jax.Array:
    """(n,) squared metric distances from one embedded posture to every stored grasp.

    Args:
        index_t: (7 + n_dofs, n) embedded stored grasps, one row per feature. Feature-major,
            so that every operation runs along the grasps (XLA's CPU backend does not
            vectorise a trailing axis of 4 or 11): 1.3-1.8x faster than grasp-major rows
            for batches of postures and sets of 10,000 grasps, the same for one posture.
        feat: (7 + n_dofs,) embedded posture.
    """
    lin = index_t - feat[:, None]
    d_lin = jnp.sum(lin[:3] ** 2, axis=0) + jnp.sum(lin[7:] ** 2, axis=0)
    theta = quat_angle(index_t[3:7], feat[3:7, None], jnp, axis=0)  # geodesic angle
    return d_lin + theta * theta


@partial(jax.jit, static_argnames="k")
def _nearest(index_t: jax.Array, inv_scale: jax.Array, postures: jax.Array, k: int):
    """k nearest stored grasps of each posture: ((b, k) indices, (b, k) distances).

    Args:
        index_t: (7 + n_dofs, n) embedded stored grasps, feature-major.
        inv_scale: (3 + n_dofs,) 1 / object radius (x3), then 1 / DoF range.
        postures: (b, size) float32 pose vectors.
        k: neighbours per posture.
    """
    sq = jax.vmap(lambda f: _squared_distances(index_t, f))(_embed(postures, inv_scale))
    if k == 1:
        idx = jnp.argmin(sq, axis=1)[:, None]
        return idx, jnp.sqrt(jnp.take_along_axis(sq, idx, axis=1))
    neg, idx = jax.lax.top_k(-sq, k)
    return idx, jnp.sqrt(-neg)


# --------------------------------------------------------------------------- GraspSet


def _jsonable(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _jsonable(dataclasses.asdict(value))
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


#: The GraspSet fields with one row per grasp.
_PER_GRASP = ("poses", "qpos", "epsilon", "contact_points", "contact_normals", "contact_mask",
              "contact_geom", "settle", "pulls_held")


@dataclass(frozen=True, eq=False)
class GraspSet:
    """Stable grasps of one hand on one object (see the module docstring for the fields)."""

    poses: np.ndarray  # (n, size) float64
    qpos: np.ndarray  # (n, nq) float64
    epsilon: np.ndarray  # (n,) float64
    contact_points: np.ndarray  # (n, p, 3) float64
    contact_normals: np.ndarray  # (n, p, 3) float64
    contact_mask: np.ndarray  # (n, p) bool
    history: dict = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)
    message: str = ""
    contact_geom: np.ndarray | None = None  # (n, p) int, -1 unknown
    settle: np.ndarray | None = None  # (n, 3) float: displacement m, turn deg, fingers
    pulls_held: np.ndarray | None = None  # (n,) int, -1 not run

    def __post_init__(self) -> None:
        n = len(self.poses)
        defaults = {"contact_geom": np.full(np.shape(self.contact_mask), -1, np.int64),
                    "settle": np.full((n, 3), np.nan), "pulls_held": np.full(n, -1, np.int64)}
        for name, value in defaults.items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        for name in _PER_GRASP:
            if len(getattr(self, name)) != n:
                raise UserError(
                    f"GraspSet.{name} has {len(getattr(self, name))} rows but poses has {n}"
                )

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def hand_name(self) -> str:
        return self.metadata.get("hand", {}).get("name", "?")

    @property
    def object_name(self) -> str:
        return self.metadata.get("object", {}).get("name", "?")

    @property
    def pose_size(self) -> int:
        return int(self.metadata.get("hand", {}).get("pose_size", self.poses.shape[1]))

    @cached_property
    def scales(self) -> MetricScales:
        """The nearest-grasp metric's scales, from the metadata."""
        hand = self.metadata["hand"]
        dof_range = np.asarray(hand["dof_upper"], float) - np.asarray(hand["dof_lower"], float)
        return MetricScales(
            translation=float(self.metadata["object"]["max_radius"]),
            dof_range=np.maximum(dof_range, 1e-9),
        )

    @cached_property
    def _inv_scale(self) -> jax.Array:
        return jnp.asarray(np.concatenate([
            np.full(3, 1.0 / self.scales.translation), 1.0 / self.scales.dof_range]), jnp.float32)

    @cached_property
    def _index(self) -> jax.Array:
        """(7 + n_dofs, n) embedded stored grasps, feature-major (see ``_nearest``)."""
        return _embed(jnp.asarray(self.poses, jnp.float32), self._inv_scale).T

    def best(self, n: int = 1) -> np.ndarray:
        """Indices of the ``n`` grasps with the largest epsilon, best first."""
        return np.argsort(-self.epsilon, kind="stable")[:n]

    def nearest(self, posture, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` stable grasps nearest to a hand posture (jitted brute force).

        Args:
            posture: (size,) one pose vector or (b, size) a batch, in the hand's layout.
            k: how many neighbours, 1 <= k <= len(self).

        Returns:
            ``(indices, distances)``: (k,) each for one posture, (b, k) for a batch,
            nearest first, distances in the metric of the module docstring.

        Raises:
            ValueError: empty set, wrong posture length, NaN/inf posture or bad ``k``.
        """
        if len(self) == 0:
            raise UserError(
                f"this GraspSet is empty: {self.message or 'the run found no stable grasp'}"
            )
        arr = np.asarray(posture, dtype=np.float64)
        single = arr.ndim == 1
        batch = arr[None] if single else arr
        if batch.ndim != 2 or batch.shape[1] != self.poses.shape[1]:
            raise UserError(
                f"posture has shape {arr.shape}; the {self.hand_name} hand's pose vectors have "
                f"{self.poses.shape[1]} entries (wrist translation 3, rotation vector 3, "
                f"{self.poses.shape[1] - 6} DoFs)"
            )
        if not np.all(np.isfinite(batch)):
            raise UserError("posture contains NaN or inf values")
        if not 1 <= int(k) <= len(self):
            raise UserError(f"k must be between 1 and {len(self)} (the set's size), got {k}")
        idx, dist = _nearest(self._index, self._inv_scale, batch.astype(np.float32), int(k))
        idx, dist = np.asarray(idx), np.asarray(dist, dtype=np.float64)
        return (idx[0], dist[0]) if single else (idx, dist)

    def save(self, path) -> Path:
        """Write the set to ``path`` (``.npz``) atomically; returns the path."""
        path = Path(path)
        if path.suffix != ".npz":
            raise UserError(f"grasp files are .npz; got {path.name!r}")
        arrays = dict(
            format=np.asarray(FORMAT),
            format_version=np.asarray(FORMAT_VERSION, dtype=np.int64),
            poses=np.asarray(self.poses, np.float64),
            qpos=np.asarray(self.qpos, np.float64),
            epsilon=np.asarray(self.epsilon, np.float64),
            contact_points=np.asarray(self.contact_points, np.float64),
            contact_normals=np.asarray(self.contact_normals, np.float64),
            contact_mask=np.asarray(self.contact_mask, bool),
            contact_geom=np.asarray(self.contact_geom, np.int64),
            settle=np.asarray(self.settle, np.float64),
            pulls_held=np.asarray(self.pulls_held, np.int64),
            history=np.asarray(json.dumps(_jsonable(self.history), sort_keys=True)),
            metadata=np.asarray(json.dumps(_jsonable(self.metadata), sort_keys=True)),
            message=np.asarray(self.message),
        )
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **arrays)
        return path

    def replace(self, **changes) -> GraspSet:
        """A copy with some fields replaced (e.g. ``history`` with validation results)."""
        return dataclasses.replace(self, **changes)

    def select(self, indices) -> GraspSet:
        """The grasps at ``indices`` (an index array or a boolean mask), every per-grasp
        field sliced alike; history and metadata are kept."""
        idx = np.asarray(indices)
        idx = np.flatnonzero(idx) if idx.dtype == bool else idx.astype(int).reshape(-1)
        return dataclasses.replace(self, **{name: getattr(self, name)[idx]
                                            for name in _PER_GRASP})

    def check_compatible(self, hand=None, obj=None) -> None:
        """Raise :class:`GraspFileError` unless the set was made for this hand and object."""
        if hand is not None:
            meta = self.metadata.get("hand", {})
            if meta.get("hash") != hand.hash:
                raise GraspFileError(
                    f"these grasps were made for the hand {meta.get('name')!r} "
                    f"(hash {str(meta.get('hash'))[:12]}), not for {hand.name!r} "
                    f"(hash {hand.hash[:12]}); plan again with this hand"
                )
        if obj is not None:
            meta = self.metadata.get("object", {})
            if meta.get("hash") != obj.hash:
                raise GraspFileError(
                    f"these grasps were made for the object {meta.get('name')!r} at scale "
                    f"{meta.get('scale')} (hash {str(meta.get('hash'))[:12]}), not for "
                    f"{obj.name!r} at scale {obj.scale} (hash {obj.hash[:12]}); plan again "
                    "with this object, or load it with the scale the file records"
                )


def hand_metadata(hand) -> dict:
    """The metadata that identifies a hand in a grasp file."""
    builtin = Path(hand.path).resolve() == (assets_dir() / "hands" / f"{hand.name}.xml").resolve()
    return {
        "name": hand.name,
        "path": None if builtin else str(hand.path),
        "hash": hand.hash,
        "pose_size": int(hand.layout.size),
        "dof_names": list(hand.layout.dof_names),
        "dof_lower": np.asarray(hand.dof_lower, float).tolist(),
        "dof_upper": np.asarray(hand.dof_upper, float).tolist(),
        "pads": list(hand.pads.names),
        "nq": int(hand.mj_model.nq),
    }


def object_metadata(obj) -> dict:
    """The metadata that identifies an object (and its scale) in a grasp file."""
    return {
        "name": obj.name,
        "path": obj.path,
        "hash": obj.hash,
        "scale": float(obj.scale),
        "repair": bool(getattr(obj, "repaired", False)),
        "genus": int(obj.genus),
        "max_radius": float(obj.max_radius),
        "center_of_mass": np.asarray(obj.center_of_mass, float).tolist(),
        "triangles": int(len(obj.mesh.faces)),
        # how the object was loaded, so that it is reloaded the same way
        "resolution": round(float(obj.field.spacing), 9),
        "surface_samples": int(len(obj.surface_points)),
    }


def make_grasp_set(
    hand,
    obj,
    poses,
    epsilon,
    contact_points,
    contact_normals,
    contact_mask,
    *,
    history: dict | None = None,
    config: Any = None,
    seed: int | None = None,
    message: str = "",
    contact_geom=None,
    settle=None,
    pulls_held=None,
) -> GraspSet:
    """Assemble a :class:`GraspSet` with its metadata.

    Args:
        hand: the :class:`~genusgrasp.hands.Hand` the grasps are for.
        obj: the :class:`~genusgrasp.objects.GraspObject` they grasp.
        poses: (n, size) pose vectors.
        epsilon: (n,) exact epsilons.
        contact_points: (n, c, 3) contact points.
        contact_normals: (n, c, 3) inward normals.
        contact_mask: (n, c) real contacts.
        history: the run's Table I/II figures.
        config: the run's configuration (a dataclass or a dict).
        seed: the run's seed.
        message: why the set is empty and what to change.
        contact_geom, settle, pulls_held: see the module docstring (default: unknown).
    """
    poses = np.asarray(poses, np.float64).reshape(-1, hand.layout.size)
    n = len(poses)
    mask = np.asarray(contact_mask, bool)
    c = mask.shape[-1] if mask.ndim == 2 else 0  # contacts per grasp
    # NumPy in, float64 NumPy out: host maths, no JAX op compiled per grasp count
    qpos = pose_to_qpos(hand, poses) if n else np.zeros((0, hand.mj_model.nq))
    metadata = {
        "hand": hand_metadata(hand),
        "object": object_metadata(obj),
        "config": _jsonable(config) if config is not None else {},
        "seed": seed,
        "versions": package_versions(),
    }
    return GraspSet(
        poses=poses,
        qpos=qpos,
        epsilon=np.asarray(epsilon, np.float64).reshape(n),
        contact_points=np.asarray(contact_points, np.float64).reshape(n, c, 3),
        contact_normals=np.asarray(contact_normals, np.float64).reshape(n, c, 3),
        contact_mask=np.asarray(contact_mask, bool).reshape(n, c),
        history=history or {},
        metadata=metadata,
        message=message,
        contact_geom=None if contact_geom is None else np.asarray(contact_geom, np.int64),
        settle=None if settle is None else np.asarray(settle, np.float64).reshape(n, 3),
        pulls_held=None if pulls_held is None else np.asarray(pulls_held, np.int64),
    )


_REQUIRED_KEYS = (
    "format", "format_version", "poses", "qpos", "epsilon", "contact_points",
    "contact_normals", "contact_mask", "history", "metadata", "message",
)
_OPTIONAL_KEYS = ("contact_geom", "settle", "pulls_held")  # from version 2


def load_grasps(path, *, hand=None, obj=None) -> GraspSet:
    """Read a grasp file written by :meth:`GraspSet.save`.

    Args:
        path: the ``.npz`` file.
        hand: if given, the file must have been made for this hand.
        obj: if given, the file must have been made for this object at this scale.

    Raises:
        GraspFileError: missing, unreadable, truncated or foreign file, another format
            version, or a file made for another hand or object.
    """
    path = Path(path)
    if not path.is_file():
        raise GraspFileError(f"grasp file {str(path)!r} does not exist")
    with open(path, "rb") as fh:
        magic = fh.read(4)
    if magic != b"PK\x03\x04":
        raise GraspFileError(
            f"{path} is not a grasp file: it is not an .npz archive (grasp files are written "
            "by `genusgrasp plan` or GraspSet.save)")
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in _REQUIRED_KEYS if k not in data.files]
            if missing:
                raise GraspFileError(
                    f"{path} is not a genusgrasp grasp file (missing {', '.join(missing)})"
                )
            if str(data["format"]) != FORMAT:
                raise GraspFileError(f"{path} is not a genusgrasp grasp file")
            version = int(data["format_version"])
            if version not in READ_VERSIONS:
                raise GraspFileError(
                    f"{path} has grasp-file format version {version}; this genusgrasp reads "
                    f"versions {', '.join(map(str, READ_VERSIONS))}: plan again, or use the "
                    "genusgrasp release that wrote it"
                )
            loaded = {k: data[k] for k in _REQUIRED_KEYS}
            optional = {k: data[k] for k in _OPTIONAL_KEYS if k in data.files}
    except GraspFileError:
        raise
    except (zipfile.BadZipFile, zlib.error, OSError, ValueError, EOFError, KeyError) as exc:
        raise GraspFileError(
            f"{path} could not be read as a grasp file ({type(exc).__name__}: {exc}); "
            "it may be truncated or corrupted: plan again to rewrite it"
        ) from None
    _check_arrays(path, loaded, optional)
    try:
        grasps = GraspSet(
            poses=loaded["poses"],
            qpos=loaded["qpos"],
            epsilon=loaded["epsilon"],
            contact_points=loaded["contact_points"],
            contact_normals=loaded["contact_normals"],
            contact_mask=loaded["contact_mask"],
            history=json.loads(str(loaded["history"])),
            metadata=json.loads(str(loaded["metadata"])),
            message=str(loaded["message"]),
            **optional,
        )
    except (ValueError, TypeError, json.JSONDecodeError) as exc:
        raise GraspFileError(f"{path} is inconsistent: {exc}") from None
    _check_metadata(path, grasps.metadata, grasps.history, grasps.poses.shape[1])
    grasps.check_compatible(hand, obj)
    return grasps


def _check_arrays(path: Path, loaded: dict, optional: dict) -> None:
    """Shapes, dtypes and finiteness of a grasp file's arrays (GraspFileError if wrong)."""
    def bad(what: str) -> GraspFileError:
        return GraspFileError(f"{path} is damaged: {what}; plan again to rewrite it")

    poses = loaded["poses"]
    if poses.ndim != 2 or poses.shape[1] < 7 or not np.issubdtype(poses.dtype, np.number):
        raise bad(f"'poses' must be an (n, size >= 7) number array, found shape "
                  f"{poses.shape} of {poses.dtype}")
    n = len(poses)
    if not np.all(np.isfinite(poses)):
        rows = np.flatnonzero(~np.all(np.isfinite(poses), axis=1))
        raise bad(f"'poses' has NaN or inf values (grasps {rows[:5].tolist()})")
    eps = loaded["epsilon"]
    if eps.shape != (n,) or not np.issubdtype(eps.dtype, np.number) \
            or not np.all(np.isfinite(eps)):
        raise bad(f"'epsilon' must be {n} finite numbers, found shape {eps.shape}")
    qpos = loaded["qpos"]
    if qpos.ndim != 2 or len(qpos) != n or not np.issubdtype(qpos.dtype, np.number):
        raise bad(f"'qpos' must be an ({n}, nq) number array, found shape {qpos.shape}")
    pts, nrm, mask = (loaded[k] for k in ("contact_points", "contact_normals", "contact_mask"))
    if pts.ndim != 3 or pts.shape[0] != n or pts.shape[2] != 3 or nrm.shape != pts.shape \
            or mask.shape != pts.shape[:2]:
        raise bad(f"the contact arrays must be ({n}, c, 3), ({n}, c, 3) and ({n}, c), found "
                  f"{pts.shape}, {nrm.shape} and {mask.shape}")
    for name, value in optional.items():
        if len(np.atleast_1d(value)) != n:
            raise bad(f"{name!r} has {len(np.atleast_1d(value))} rows for {n} grasps")
    for name in ("history", "metadata", "message"):
        if loaded[name].shape != () or loaded[name].dtype.kind != "U":
            raise bad(f"{name!r} must be one string, found shape {loaded[name].shape} of "
                      f"{loaded[name].dtype}")


def _check_metadata(path: Path, metadata, history, pose_size: int) -> None:
    """The hand and object records a grasp file needs (GraspFileError if wrong)."""
    def bad(what: str) -> GraspFileError:
        return GraspFileError(f"{path} is damaged: {what}; plan again to rewrite it")

    if not isinstance(history, dict):
        raise bad(f"its history is not a JSON object (found {type(history).__name__})")
    if not isinstance(metadata, dict):
        raise bad(f"its metadata is not a JSON object (found {type(metadata).__name__})")
    for part in ("hand", "object"):
        if not isinstance(metadata.get(part), dict) or not metadata[part].get("name"):
            raise bad(f"its metadata has no {part} record")
    size = metadata["hand"].get("pose_size")
    if size is not None and size != pose_size:
        raise bad(f"its poses have {pose_size} entries but its hand "
                  f"{metadata['hand']['name']!r} has {size}")
    for name in ("scale", "max_radius", "resolution", "surface_samples"):
        value = metadata["object"].get(name)
        if value is not None and not (isinstance(value, (int, float))
                                      and not isinstance(value, bool)
                                      and np.isfinite(value) and value > 0):
            raise bad(f"the object's {name} is {value!r}, not a positive number")
