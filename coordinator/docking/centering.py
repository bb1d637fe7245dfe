"""Medium range's policy: from the methods' answers to one small move, gated on what this robot can do.

The methods (:mod:`coordinator.medium_range`) say where the plates are and
which way is centred; this decides the move of one step and whether medium
range is done: the gap the derivatives are taken at (G2 from the kinematic
model, whose readings cannot tell it; G3 fitted from the readings while they
are not saturated, then the model's gap corrected by the error learnt
there), the directions a planar robot can move, and how fast the gap closes.
"""

from __future__ import annotations

import math

import numpy as np

from coordinator import medium_range as mr
from coordinator.docking.profile import DockingProfile
from physics.parts.datasheet import Datasheet
from physics.parts.geometry import wrap_angle
from physics.parts.mating import aligned_offset

Step = tuple[np.ndarray, np.ndarray, bool]
"""(the offset the step starts from, the move to make, done)."""


class CenteringPolicy:
    """One docking's medium-range decisions, with what it has learnt so far (the gap bias)."""

    def __init__(self, sheet: Datasheet, profile: DockingProfile, planar: bool) -> None:
        self.sheet, self.profile, self.planar = sheet, profile, planar
        self.generation = sheet.name
        self.gap_bias: float | None = None
        self.error = (0.0, 0.0)
        """The last centering step's lateral (m) and largest angle (rad) left, for the debug log."""
        self.handed_over = False
        """Auto: the computed offset has brought the faces to its aim; centering from now on."""

    def calibrate_gap(self, model: np.ndarray, measured: float) -> None:
        """Learn the kinematic model's gap error while the IR can still measure the gap."""
        band = self.profile.ir_gap_band_m
        if band[0] <= measured <= band[1]:
            bias = float(model[0]) - measured
            self.gap_bias = bias if self.gap_bias is None else 0.7 * self.gap_bias + 0.3 * bias

    def mask(self, d: np.ndarray) -> np.ndarray:
        """Planar robots cannot move out of their plane: drop z, alpha and beta."""
        if self.planar:
            d = d.copy()
            d[[2, 3, 4]] = 0.0
        return d

    def centering(self, readings: np.ndarray, model: np.ndarray, end_gap: float) -> Step:
        """The paper's centering step, gated on the directions this robot can move."""
        p = self.profile
        ambient = p.ambient_counts
        saturated_below = p.ir_gap_band_m[0]
        if self.sheet.ir.gap_from_readings:
            st = mr.centering_step(self.generation, readings, ambient=ambient)
            self.calibrate_gap(model, st.gap)
            if st.gap < saturated_below:
                gap = max(0.0, float(model[0]) - (self.gap_bias or 0.0))
                st = mr.centering_step(self.generation, readings, gap=gap, ambient=ambient)
            else:
                gap = st.gap
        else:
            gap = max(float(model[0]), mr.G2_MIN_GAP)
            st = mr.centering_step(self.generation, readings, gap=gap, ambient=ambient)
        d = (self.planar_centering(st, float(model[5]), p.yaw_prior_counts_per_deg)
             if self.planar else st.delta)
        self.error = (math.hypot(d[1], d[2]), float(np.max(np.abs(d[3:]))))
        off = max(math.hypot(d[1], d[2]) / p.centring_gate_m,
                  float(np.max(np.abs(d[3:]))) / p.centring_gate_rad)
        if self.sheet.ir.gap_from_readings and gap < saturated_below:
            dx = end_gap - gap          # saturated: close on the calibrated model
        elif st.dE_dx > 0.0 and st.d2E_dx2 > 1e-12:
            dx = -st.dE_dx / st.d2E_dx2 * 1e-3
        else:
            dx = -0.002                 # past the curves' peak (G2 ~36 mm): close in
        # Close in while centred, more slowly the further off centre the step says.
        dx = max(dx / (1.0 + off * off), end_gap - gap)
        dx = max(-p.max_close_m, min(p.max_close_m, dx))
        delta = d * st.step_scale
        delta[0] = dx
        done = off < 1.0 and gap <= end_gap + 2e-4
        return aligned_offset(gap), delta, done

    @staticmethod
    def planar_centering(st: mr.CenteringStep, model_yaw: float, prior: float) -> np.ndarray:
        """The centering step solved for the in-plane directions alone (y and gamma).

        A planar robot cannot correct z, alpha or beta; solving for all five
        and dropping three would let their imbalance (a sagging plate, a
        tilted part) leak into the two it can move. The yaw also carries the
        kinematic model's belief (``model_yaw``, rad) as a prior of ``prior``
        counts per degree (the profile's ``yaw_prior_counts_per_deg``).
        """
        idx = [0, 4]                                   # y, gamma in (y, z, alpha, beta, gamma)
        h = st.H[np.ix_(idx, idx)].copy()
        j = st.J[idx].copy()
        s_max = float(st.singular_values[0]) if st.singular_values.size else 0.0
        lam = 0.3 ** 2 + (0.05 * s_max) ** 2           # centering_step's default damping
        w2 = prior ** 2
        h[1, 1] += w2
        j[1] += w2 * math.degrees(model_yaw)
        # Where centering_step holds the lateral and angles (past G2's peak, G3
        # saturated), so does this.
        held = not np.any(st.delta[1:])
        dp = (np.zeros(2) if held or not st.used.any()
              else -np.linalg.solve(h + lam * np.eye(2), j))
        d = np.zeros(6)
        d[0] = st.delta[0]
        d[1] = dp[0] * 1e-3                            # mm -> m
        d[5] = math.radians(float(dp[1]))              # deg -> rad
        return d

    def offset(self, p: np.ndarray, end_gap: float, translation_only: bool = False) -> Step:
        """Toward aligned at ``end_gap`` from a computed offset, in a small move.

        ``translation_only`` (auto): the angles are left to centering, which
        is far less sensitive to the plates' part errors.
        """
        goal = aligned_offset(end_gap)
        d = goal - p
        d[3:] = [wrap_angle(float(v)) for v in d[3:]]
        if translation_only:
            d[3:] = 0.0
            goal[0] = max(end_gap, self.profile.ir_gap_band_m[0])
            d[0] = goal[0] - p[0]
            # Brought to where the IR still measures the gap: centering takes it from
            # here (waiting for the gap estimate to leave the band could take for ever).
            self.handed_over = self.handed_over or abs(d[0]) < 3e-4
        d = self.mask(d)
        lateral = math.hypot(p[1], p[2])
        angle = float(np.max(np.abs(d[3:])))
        done = (abs(d[0]) < 3e-4 and lateral < self.profile.centred_m
                and angle < self.profile.centred_rad and not translation_only)
        scale = min(0.6, 0.003 / max(float(np.linalg.norm(d[:3])), 1e-9),
                    math.radians(3.0) / max(angle, 1e-9))
        return p, scale * d, done
