"""Weld equality constraints that hold latched plates together in MuJoCo.

Every candidate plate pair gets a weld declared in the model XML, inactive
(:func:`weld_xml`, :func:`add_welds_to_xml`). At run time
:class:`WeldManager` switches them on and off through ``data.eq_active``
and sets the held relative pose in ``model.eq_data``, always to the *seated*
pose in the nearest of the four mating orientations
(``physics.parts.mating.mated_transform``), so the plates snap into the mated pose
rather than keeping whatever slightly-off pose they had. The state lives in
Python, so :meth:`WeldManager.reapply` restores it after a recompile.

MuJoCo weld, body semantics (checked against mujoco 4.0.1's engine,
``mj_instantiateEquality``): with ``d = eq_data[i]``,

* ``d[0:3]`` anchor: a point in body2's frame;
* ``d[3:6]``: the point in body1's frame that the anchor must coincide with,
  i.e. ``p + R @ anchor`` for a held pose (p, R) of body2 in body1;
* ``d[6:10]``: quaternion (w, x, y, z) of body2 in body1's frame;
* ``d[10]``: torquescale.

The compiler copies the XML ``relpose`` into ``d[3:10]`` unchanged, so the
generator writes it in that same form. Activation is ``data.eq_active[i]``
(``model.eq_active0`` is the initial value a fresh ``MjData`` takes).

The anchor is put at plate 2's site, so the weld point is the centre of the
mated faces: ``d[3:6]`` is then simply plate 1's site position in body1.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Iterable, Sequence

import mujoco
import numpy as np

from physics.parts.geometry import matrix_from_quat, quat_from_matrix, rotation_angle
from physics.parts.mating import PlatePose, mated_rotation, mating_error

WELD_PREFIX = "weld__"
WELD_SOLREF = (0.004, 1.0)
"""Weld stiffness: time constant 4 ms (twice the 2 ms physics step, the
smallest MuJoCo accepts by default), critically damped (assumed, as the
contact solref in ``physics/model.py``)."""
WELD_SOLIMP = (0.99, 0.999, 0.001, 0.5, 2.0)
"""Weld impedance: nearly hard (assumed; MuJoCo's default is 0.9 0.95 0.001 0.5 2)."""
WELD_TORQUESCALE = 1.0
"""Weight of the angular residual against the linear one (MuJoCo's default)."""


def _fmt(values: Iterable[float]) -> str:
    return " ".join(f"{float(v):.9g}" for v in values)


@dataclass(frozen=True)
class SitePose:
    """Local pose of a plate site in its body: position and quaternion (w, x, y, z)."""

    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)

    def rotation(self) -> np.ndarray:
        return matrix_from_quat(self.quat)


def weld_name(site1: str, site2: str) -> str:
    """Name of the weld between two plate sites (parseable: see :func:`parse_weld_name`)."""
    return f"{WELD_PREFIX}{site1}__{site2}"


def parse_weld_name(name: str) -> tuple[str, str] | None:
    """The two site names of a :func:`weld_name`, or None for other names."""
    if not name.startswith(WELD_PREFIX):
        return None
    parts = name[len(WELD_PREFIX):].split("__")
    return (parts[0], parts[1]) if len(parts) == 2 and all(parts) else None


@dataclass(frozen=True)
class WeldSpec:
    """One candidate plate pair: bodies, plate sites and the sites' local poses."""

    body1: str
    body2: str
    site1: str
    site2: str
    site1_pose: SitePose = field(default_factory=SitePose)
    site2_pose: SitePose = field(default_factory=SitePose)

    @property
    def name(self) -> str:
        return weld_name(self.site1, self.site2)


def seated_eq_data(site1: SitePose, site2: SitePose, orientation: int
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(anchor, d[3:6], quat) holding body2 so its plate is seated on body1's in ``orientation``.

    Body2 in body1: T = S1 @ M_k @ S2^-1, with S the site poses and M_k the
    mated transform at zero gap; anchor at site 2, so d[3:6] = site 1's position.
    """
    r1, r2 = site1.rotation(), site2.rotation()
    rot = r1 @ mated_rotation(orientation) @ r2.T
    return np.array(site2.pos, dtype=float), np.array(site1.pos, dtype=float), quat_from_matrix(rot)


def weld_xml(specs: Iterable[WeldSpec], *, solref: Sequence[float] = WELD_SOLREF,
             solimp: Sequence[float] = WELD_SOLIMP, torquescale: float = WELD_TORQUESCALE) -> str:
    """An ``<equality>`` block with one inactive weld per spec, relpose = seated in orientation 0."""
    lines = []
    for s in specs:
        anchor, point, quat = seated_eq_data(s.site1_pose, s.site2_pose, 0)
        lines.append(
            f'<weld name="{s.name}" body1="{s.body1}" body2="{s.body2}" active="false" '
            f'anchor="{_fmt(anchor)}" relpose="{_fmt(point)} {_fmt(quat)}" '
            f'torquescale="{torquescale:.9g}" solref="{_fmt(solref)}" solimp="{_fmt(solimp)}"/>')
    return "<equality>\n    " + "\n    ".join(lines) + "\n  </equality>" if lines else ""


def add_welds_to_xml(xml: str, specs: Iterable[WeldSpec], **kwargs: object) -> str:
    """Insert the welds of :func:`weld_xml` into a model's XML (into an existing
    ``<equality>`` block if there is one, else just before ``</mujoco>``)."""
    block = weld_xml(specs, **kwargs)  # type: ignore[arg-type]
    if not block:
        return xml
    if re.search(r"<equality\s*>", xml):
        inner = block[len("<equality>"):-len("</equality>")]
        return re.sub(r"</equality\s*>", lambda _m: inner + "</equality>", xml, count=1)
    idx = xml.rfind("</mujoco>")
    if idx < 0:
        raise ValueError("not a MuJoCo model: no </mujoco>")
    return xml[:idx] + "  " + block + "\n" + xml[idx:]


def site_pose_in_body(model: mujoco.MjModel, site: str) -> tuple[str, SitePose]:
    """Body name and local pose of a site in a compiled model."""
    sid = _id(model, mujoco.mjtObj.mjOBJ_SITE, site)
    body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.site_bodyid[sid]))
    return body, _site_pose(model, sid)


def specs_from_model(model: mujoco.MjModel, pairs: Iterable[tuple[str, str]]) -> list[WeldSpec]:
    """Weld specs for plate-site pairs, bodies and offsets read from a compiled model
    (typically the model compiled once without the equality block)."""
    out = []
    for s1, s2 in pairs:
        b1, p1 = site_pose_in_body(model, s1)
        b2, p2 = site_pose_in_body(model, s2)
        out.append(WeldSpec(b1, b2, s1, s2, p1, p2))
    return out


def plate_pose(model: mujoco.MjModel, data: mujoco.MjData, site: str | int) -> PlatePose:
    """World pose of a plate site (valid after ``mj_forward`` / ``mj_step``)."""
    sid = site if isinstance(site, int) else _id(model, mujoco.mjtObj.mjOBJ_SITE, site)
    return PlatePose.of(data.site_xpos[sid], data.site_xmat[sid])


def normal_force_between(model: mujoco.MjModel, data: mujoco.MjData,
                         geoms1: Iterable[int], geoms2: Iterable[int]) -> float:
    """Total compressive normal force (N) of the active contacts between two geom sets.

    Sums ``mj_contactForce(...)[0]`` (the normal component in the contact
    frame, >= 0 for a pushing contact) over ``data.contact`` rows whose
    geom pair has one geom in each set.
    """
    g1, g2 = set(int(g) for g in geoms1), set(int(g) for g in geoms2)
    total = 0.0
    if data.ncon == 0:
        return total
    f6 = np.zeros(6)
    contacts = data.contact
    # Contacts in index order, as a loop over data.contact would take them.
    for i, (a, b), efc in zip(range(data.ncon), contacts.geom.tolist(),
                              contacts.efc_address.tolist()):
        if efc >= 0 and ((a in g1 and b in g2) or (a in g2 and b in g1)):
            mujoco.mj_contactForce(model, data, i, f6)
            total += float(f6[0])
    return total


def body_geoms(model: mujoco.MjModel, body: str | int) -> list[int]:
    """Ids of the geoms attached directly to a body."""
    bid = body if isinstance(body, int) else _id(model, mujoco.mjtObj.mjOBJ_BODY, body)
    return [g for g in range(model.ngeom) if int(model.geom_bodyid[g]) == bid]


def normal_force_between_bodies(model: mujoco.MjModel, data: mujoco.MjData,
                                body1: str | int, body2: str | int) -> float:
    """:func:`normal_force_between` over all geoms of two bodies (e.g. ``m3_b`` and ``m7_a``)."""
    return normal_force_between(model, data, body_geoms(model, body1), body_geoms(model, body2))


def _site_pose(model: mujoco.MjModel, sid: int) -> SitePose:
    pos = tuple(float(v) for v in model.site_pos[sid])
    quat = tuple(float(v) for v in model.site_quat[sid])
    return SitePose(pos, quat)  # type: ignore[arg-type]


def _id(model: mujoco.MjModel, kind: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(model, kind, name)
    if i < 0:
        raise KeyError(f"no {kind.name[6:].lower()} named {name!r} in the model")
    return int(i)


@dataclass
class _Held:
    orientation: int | None                 # None: an explicit relpose was given
    anchor: np.ndarray
    point: np.ndarray
    quat: np.ndarray


class WeldManager:
    """Switches the predeclared plate welds of a compiled model on and off.

    Specs are taken from ``specs`` or, by default, discovered from every weld
    whose name is a :func:`weld_name` (sites and offsets read from the model).
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData,
                 specs: Iterable[WeldSpec] | None = None) -> None:
        self._explicit = {s.name: s for s in specs} if specs is not None else None
        self._held: dict[str, _Held] = {}
        self._bind(model, data)

    def _bind(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self.model, self.data = model, data
        self._eq: dict[str, int] = {}
        self._sites: dict[str, tuple[int, int]] = {}
        self._site_poses: dict[str, tuple[SitePose, SitePose]] = {}
        for i in range(model.neq):
            if model.eq_type[i] != mujoco.mjtEq.mjEQ_WELD or model.eq_objtype[i] != mujoco.mjtObj.mjOBJ_BODY:
                continue
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_EQUALITY, i)
            if not name:
                continue
            if self._explicit is not None:
                spec = self._explicit.get(name)
                if spec is None:
                    continue
                sites = (spec.site1, spec.site2)
            else:
                parsed = parse_weld_name(name)
                if parsed is None:
                    continue
                sites = parsed
            s1 = _id(model, mujoco.mjtObj.mjOBJ_SITE, sites[0])
            s2 = _id(model, mujoco.mjtObj.mjOBJ_SITE, sites[1])
            if (int(model.site_bodyid[s1]) != int(model.eq_obj1id[i])
                    or int(model.site_bodyid[s2]) != int(model.eq_obj2id[i])):
                raise ValueError(f"weld {name!r}: its sites are not on its body1 and body2")
            self._eq[name] = i
            self._sites[name] = (s1, s2)
            self._site_poses[name] = (_site_pose(model, s1), _site_pose(model, s2))
        if self._explicit is not None:
            missing = sorted(set(self._explicit) - set(self._eq))
            if missing:
                raise KeyError(f"welds not in the model: {missing}")

    @property
    def names(self) -> list[str]:
        """Names of the managed welds."""
        return sorted(self._eq)

    def eq_id(self, name: str) -> int:
        """Equality index of a managed weld."""
        try:
            return self._eq[name]
        except KeyError:
            raise KeyError(f"no managed weld named {name!r}") from None

    def current_orientation(self, name: str) -> int:
        """Nearest mating orientation of the weld's two plates in the current data."""
        s1, s2 = self._sites[name]
        return mating_error(plate_pose(self.model, self.data, s1),
                            plate_pose(self.model, self.data, s2)).orientation

    def activate(self, name: str, orientation: int | None = None,
                 relpose: tuple[Sequence[float], Sequence[float]] | None = None) -> int | None:
        """Switch a weld on, holding the plates seated.

        ``orientation`` None: the nearest of the four orientations now (needs
        current site poses: call after ``mj_forward`` or ``mj_step``).
        ``relpose`` (position, quaternion of body2 in body1) overrides the
        seated pose. Returns the orientation used (None for an explicit relpose).
        """
        i = self.eq_id(name)
        p1, p2 = self._site_poses[name]
        if relpose is not None:
            pos, quat = np.asarray(relpose[0], float), np.asarray(relpose[1], float)
            quat = quat / np.linalg.norm(quat)
            anchor = np.array(p2.pos, dtype=float)
            held = _Held(None, anchor, pos + matrix_from_quat(quat) @ anchor, quat)
        else:
            k = self.current_orientation(name) if orientation is None else int(orientation) % 4
            held = _Held(k, *seated_eq_data(p1, p2, k))
        self._held[name] = held
        self._write(i, held)
        return held.orientation

    def deactivate(self, name: str) -> None:
        """Switch a weld off (the plates are free)."""
        i = self.eq_id(name)
        self._held.pop(name, None)
        self.data.eq_active[i] = 0

    def is_active(self, name: str) -> bool:
        """Whether the weld is on in the current data."""
        return bool(self.data.eq_active[self.eq_id(name)])

    def orientation(self, name: str) -> int | None:
        """Orientation a weld holds (None if inactive or given an explicit relpose)."""
        held = self._held.get(name)
        return held.orientation if held else None

    @property
    def active(self) -> list[str]:
        """Names of the welds switched on through this manager."""
        return sorted(self._held)

    def reapply(self, model: mujoco.MjModel | None = None, data: mujoco.MjData | None = None) -> None:
        """Re-bind to a recompiled model/data (if given) and re-set every weld's
        relative pose and activation from the state kept here."""
        if model is not None or data is not None:
            if model is None or data is None:
                raise ValueError("give both model and data, or neither")
            self._bind(model, data)
        for name, i in self._eq.items():
            held = self._held.get(name)
            if held is None:
                self.data.eq_active[i] = 0
            else:
                self._write(i, held)

    def _write(self, i: int, held: _Held) -> None:
        self.model.eq_data[i, 0:3] = held.anchor
        self.model.eq_data[i, 3:6] = held.point
        self.model.eq_data[i, 6:10] = held.quat
        self.data.eq_active[i] = 1

    def tension(self, name: str, normal: np.ndarray) -> float:
        """Force (N) with which an active weld holds its body2 against being pulled away
        from body1 along ``normal`` (world, body1's outward plate normal); <= 0 when
        nothing pulls. MuJoCo's weld residual is anchor1 - anchor2 with the Jacobian
        J1 - J2, so its first three efc forces act on body1 and, reversed, on body2."""
        i = self.eq_id(name)
        if not self.data.eq_active[i]:
            return 0.0
        ne = int(self.data.ne)   # MuJoCo puts the equality rows first: the first ne
        rows = np.flatnonzero((self.data.efc_type[:ne] == mujoco.mjtConstraint.mjCNSTR_EQUALITY)
                              & (self.data.efc_id[:ne] == i))
        if rows.size < 3:
            return 0.0
        return float(self.data.efc_force[rows[:3]] @ normal)

    def seat_error(self, name: str) -> tuple[float, float]:
        """(position m, angle rad) between plate 2's actual pose and the seated pose the
        weld holds (or, if inactive, the seated pose in the nearest orientation)."""
        s1, s2 = self._sites[name]
        a = plate_pose(self.model, self.data, s1)
        b = plate_pose(self.model, self.data, s2)
        held = self._held.get(name)
        if held is not None and held.orientation is None:
            i = self._eq[name]
            b1 = int(self.model.eq_obj1id[i])
            r1 = self.data.xmat[b1].reshape(3, 3)
            target_rot = r1 @ matrix_from_quat(held.quat) @ self._site_poses[name][1].rotation()
            target_pos = self.data.xpos[b1] + r1 @ held.point
        else:
            k = held.orientation if held is not None else mating_error(a, b).orientation
            target_rot = a.rotation @ mated_rotation(int(k))
            target_pos = a.position
        return (float(np.linalg.norm(b.position - target_pos)),
                rotation_angle(target_rot.T @ b.rotation))
