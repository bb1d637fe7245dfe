"""Pictures of a run from its log: the faces' distance over time, snapshots and an animation.

Everything comes from a run folder: ``summary.json`` (the scenario, seed,
phases) and ``log.mcap`` (the ground truth at its sim stamps); ``polybot
run`` draws ``distance.png`` from its supervisor's :class:`FaceTrack`
instead, the same truth without reading the log back. The robot is
rebuilt from the scenario (``physics.model``) and posed from each truth
message's joint angles (and, for a chain on a latched mount, its first
plate's pose), then drawn by MuJoCo's offscreen renderer. Headless: set
``MUJOCO_GL=egl`` (the default here) or ``osmesa`` before MuJoCo loads.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bus.errors import PolybotError
from deploy.face_track import FaceTrack

PHASE_COLOURS = {"long_range": "#cfe2f3", "medium_range": "#d9ead3", "short_range": "#fff2cc",
                 "latch": "#f4cccc", "release": "#d9d2e9"}


@dataclass
class RunLog:
    """What the pictures need of a run: its summary and the truth messages in sim order."""

    folder: Path
    summary: dict[str, Any]
    truth: list[tuple[float, Any]]      # (sim time s, polybot.v1.Truth)


def read_run(folder: Path) -> RunLog:
    """Read a run folder; one clear error if it is not one (or has no log)."""
    from bus.catalogue import TRUTH
    from bus.proto import polybot_pb2 as pb
    from bus.recorder import METADATA_NAME, read_polybot_log

    summary_path, log_path = folder / "summary.json", folder / "log.mcap"
    if not log_path.is_file():
        if not summary_path.is_file():
            raise PolybotError(f"{folder}: no summary.json; pass a run folder written by "
                               "`polybot run`")
        raise PolybotError(f"{folder}: no log.mcap; eval trials keep theirs only with "
                           "`polybot eval --record`")
    reader = read_polybot_log(log_path)           # reads what precedes a torn end
    meta = reader.metadata.get(METADATA_NAME, {})
    if summary_path.is_file():
        try:
            summary = json.loads(summary_path.read_text())
        except json.JSONDecodeError as err:
            raise PolybotError(f"{summary_path}: not a summary ({err}); pass a run folder") from None
    elif meta.get("scenario_path"):
        # A killed run leaves no summary: the log says what made it.
        summary = {"scenario": meta.get("scenario", ""), "scenario_path": meta["scenario_path"],
                   "seed": int(meta.get("seed", "0"))}
        if meta.get("trial"):
            summary["trial"] = int(meta["trial"])
    else:
        raise PolybotError(f"{folder}: no summary.json and a log that does not say what made it; "
                           "pass a run folder written by `polybot run`")
    offset = int(meta.get("log_time_offset_ns", "0") or 0)
    truth = [((m.log_time - offset) / 1e9, pb.Truth.FromString(m.data))
             for m in reader.messages(lambda topic: topic.endswith("/" + TRUTH.path))]
    if not truth:
        raise PolybotError(f"{log_path}: no ground-truth messages; the run never stepped")
    truth.sort(key=lambda t: t[0])
    return RunLog(folder, summary, truth)


def _scenario(summary: dict[str, Any]) -> Any:
    from physics.scenario import load_scenario
    from physics.trial import trial_scenario

    path = summary["scenario_path"]
    if not Path(path).is_file():
        raise PolybotError(f"scenario {path} (from summary.json) is not there; run from the "
                           "folder the run was made in")
    base = load_scenario(path)
    if "trial" in summary:
        return trial_scenario(base, int(summary["trial"]), summary["stream"])
    return base.with_seed(int(summary["seed"]))


# ------------------------------------------------------------ distance plot
def face_track(run: RunLog) -> FaceTrack:
    """The docking faces over the run, from its log's truth."""
    if not run.summary.get("phases"):
        raise PolybotError(f"{run.folder}: the run has no docking phases to plot")
    track = FaceTrack(*_scenario(run.summary).task.docking_faces)
    for stamp, truth in run.truth:
        track.add(stamp, truth)
    return track


def plot_run(run: RunLog, out: Path | None = None) -> Path:
    """``distance.png`` of a run read from its log (:func:`plot_track`)."""
    return plot_track(face_track(run), run.summary, out or run.folder / "distance.png")


def plot_track(track: FaceTrack, summary: dict[str, Any], out: Path) -> Path:
    """``out``: the faces' distance and angle against time, the phases (``summary``'s) shaded."""
    from matplotlib.figure import Figure     # no pyplot: its import costs half a second

    t, dist, ang = track.series()
    fig = Figure(figsize=(9, 4))
    ax = fig.subplots()
    end_time = float(t[-1]) if t.size else 0.0
    for ph in summary.get("phases", []):
        end = ph["end_s"] if ph.get("end_s") is not None else end_time
        ax.axvspan(ph["start_s"], end, color=PHASE_COLOURS.get(ph["name"], "#eeeeee"), alpha=0.8,
                   label=ph["name"].replace("_", " "))
    ax.plot(t, dist, color="black", label="distance (mm)")
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_ylim(bottom=0.0)
    ax.set_xlabel("sim time (s)")
    ax.set_ylabel("face distance, mm (ground truth)")
    ax2 = ax.twinx()
    ax2.plot(t, ang, color="tab:red", linestyle="--", label="angle (°)")
    ax2.set_ylabel("face angle, degrees", color="tab:red")
    lines = ax.get_legend_handles_labels()
    lines2 = ax2.get_legend_handles_labels()
    ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], loc="upper right", fontsize=8)
    ax.set_title(f"{summary.get('scenario', '')}: docking faces over time")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    return out


# --------------------------------------------------------------- rendering
def key_moments(run: RunLog) -> list[tuple[str, float]]:
    """(name, sim time): the start, the end of every phase, docked, released, the end."""
    moments = [("start", run.truth[0][0])]
    for ph in run.summary.get("phases", []):
        if ph.get("end_s") is None:
            continue
        moments.append((f"end of {ph['name'].replace('_', ' ')}", ph["end_s"]))
        if ph["name"] == "latch" and ph.get("ok"):
            moments.append(("docked", ph["end_s"] + 0.5))
        if ph["name"] == "release" and ph.get("ok"):
            moments.append(("released", ph["end_s"]))
    moments.append(("end", run.truth[-1][0]))
    return moments


class Posed:
    """The scenario's model, posed from truth messages, and a renderer over it."""

    def __init__(self, scenario: Any, width: int, height: int) -> None:
        os.environ.setdefault("MUJOCO_GL", "egl")
        import mujoco

        from physics.model import build_model

        self.mujoco = mujoco
        built = build_model(scenario)
        self.model, self.index = built.model, built.index
        self.data = mujoco.MjData(self.model)
        # Chains on a latched mount are free bodies: posed from their first plate A.
        self.free: dict[tuple[int, int], int] = {}
        for chain in scenario.chains:
            if chain.mount == "latched":
                jid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, f"{chain.name}_mount")
                self.free[(chain.segments[0].module_id, 0)] = int(self.model.jnt_qposadr[jid])
        limit = (self.model.vis.global_.offwidth, self.model.vis.global_.offheight)
        if width > limit[0] or height > limit[1]:
            raise PolybotError(f"--size {width}x{height}: the offscreen buffer is "
                               f"{limit[0]}x{limit[1]}; pass a size within it")
        try:
            self.renderer = mujoco.Renderer(self.model, height, width)
        except Exception as err:  # noqa: BLE001 - any GL failure gets the same fix
            raise PolybotError(f"MuJoCo could not open an offscreen renderer ({err}); set "
                               "MUJOCO_GL=egl or MUJOCO_GL=osmesa and install its library "
                               "(libegl1 / libosmesa6)") from None
        self.camera = mujoco.MjvCamera()

    def pose(self, truth: Any) -> None:
        from physics.parts.geometry import matrix_from_quat, quat_from_matrix

        for j in truth.joints:
            if j.module_id in self.index.joint_qpos:
                self.data.qpos[self.index.joint_qpos[j.module_id]] = j.angle_rad
        for p in truth.plates:
            adr = self.free.get((p.module_id, p.face))
            if adr is None:
                continue
            # Plate A's site is the body turned half a turn about z (physics/model.py).
            site_rot = matrix_from_quat((p.qw, p.qx, p.qy, p.qz))
            body_rot = site_rot @ np.diag([-1.0, -1.0, 1.0])
            self.data.qpos[adr:adr + 3] = (p.px, p.py, p.pz)
            self.data.qpos[adr + 3:adr + 7] = quat_from_matrix(body_rot)
        self.mujoco.mj_forward(self.model, self.data)

    def aim(self, points: np.ndarray) -> None:
        """Look at the whole robot from above and to the side."""
        lo, hi = points.min(axis=0), points.max(axis=0)
        self.camera.lookat[:] = (lo + hi) / 2
        self.camera.distance = max(0.3, 1.4 * float(np.linalg.norm(hi - lo)))
        self.camera.azimuth, self.camera.elevation = 120.0, -55.0

    def image(self) -> np.ndarray:
        self.renderer.update_scene(self.data, self.camera)
        return self.renderer.render().copy()

    def close(self) -> None:
        self.renderer.close()


def render_run(run: RunLog, out_dir: Path | None = None, width: int = 640, height: int = 480,
               frames: int = 90) -> list[Path]:
    """PNG snapshots of the key moments and ``run.gif`` of the whole run; their paths."""
    from PIL import Image

    out_dir = out_dir or run.folder / "render"
    out_dir.mkdir(parents=True, exist_ok=True)
    scenario = _scenario(run.summary)
    stamps = np.array([t for t, _ in run.truth])
    points = np.array([(p.px, p.py, p.pz) for _, tr in run.truth for p in tr.plates])
    posed = Posed(scenario, width, height)
    paths: list[Path] = []
    try:
        posed.aim(points)
        for i, (name, at) in enumerate(key_moments(run)):
            k = min(int(np.searchsorted(stamps, at)), len(stamps) - 1)
            posed.pose(run.truth[k][1])
            path = out_dir / f"{i:02d}-{name.replace(' ', '_')}.png"
            Image.fromarray(posed.image()).save(path)
            paths.append(path)
        picks = np.unique(np.linspace(0, len(run.truth) - 1, min(frames, len(run.truth))).astype(int))
        images = []
        for k in picks:
            posed.pose(run.truth[k][1])
            images.append(Image.fromarray(posed.image()).convert("P", palette=Image.ADAPTIVE))
        gif = out_dir / "run.gif"
        span = stamps[-1] - stamps[0]
        duration_ms = max(40, int(1000 * min(span / len(images), 8.0 / len(images))))
        images[0].save(gif, save_all=True, append_images=images[1:], duration=duration_ms, loop=0)
        paths.append(gif)
    finally:
        posed.close()
    return paths
