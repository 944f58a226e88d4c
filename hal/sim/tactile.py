"""Simulated TakkTile taxels (:class:`hal.interfaces.TactileArray`): SAPIEN contacts -> kPa -> raw MPL115A2 counts -> frames.

Per sample, for every taxel of the layout (the same file, names and order as the real array):

1. **Force on the patch.** The contact points of the last physics step between each pad link (the phalanx a strip is glued
   to) and any other body are expressed in the pad frame (the taxel frames of the URDF: origin on the pad surface, z = sensor
   normal). Points within ``pad_tolerance_m`` of the pad plane and pushing into the pad count. PhysX reports a face-to-face
   contact by the corners of the contact patch and spreads its force over them unevenly (often all on one corner), so each
   (link, body) contact's total normal force is spread uniformly over the rectangle its touching points span (those with
   force and those within ``touching_within_m``, grown by ``contact_spread_m``, the rubber's spreading), and each taxel gets
   the share that falls on its own patch (``patch_length_m`` x ``patch_width_m`` around its frame).
2. **Pressure.** ``ambient + preload + drift + transmission * F / patch_area + noise`` kPa (see
   :class:`~hal.sim.config.SimTactileConfig` for each term and its default).
3. **Counts.** The cell's own factory coefficients and die temperature run the MPL115A2 compensation backwards
   (:func:`hal.takktile.mpl115a2.padc_for_pressure`, :func:`~hal.takktile.mpl115a2.tadc_for_temperature`): integer counts
   clipped at the 10-bit rails, so an overload saturates exactly as on the real cell.
4. **Array logic.** The counts go through :class:`hal.takktile.processing.TaxelProcessor`, the code the real reader runs:
   compensation, validity (dead cells, saturation), tare, drift tracking, contact detection with hysteresis.

Timing: the array samples at ``sample_rate_hz`` of simulated time. ``read()`` returns the next sample: if the world has
already advanced past the next sample time it samples now, otherwise it steps the world up to it (blocking calls advance
simulated time). After every world reset the array is tared on ``tare_frames_on_reset`` frames of the free pads (the hand is
open at home), so a seed gives the same frames every time; ``tare()`` re-tares on demand, as on the robot.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hal.errors import ConfigError, DeviceTimeoutError
from hal.interfaces import TactileArray
from hal.layout import TaxelLayout, load_layout, taxel_frames
from hal.sim.config import SimTactileConfig
from hal.sim.device import SimDeviceLifecycle
from hal.sim.world import SimWorld
from hal.takktile import mpl115a2
from hal.takktile.processing import TaxelProcessor
from hal.types import TactileFrame

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class _Pad:
    link: str
    taxels: NDArray[np.int64]  # layout indices on this link
    T_link_pad: NDArray[np.float64]  # frame of the link's first taxel
    x_m: NDArray[np.float64]  # taxel centres along the pad's x (pad frame)
    y_m: NDArray[np.float64]


class SimTactileArray(SimDeviceLifecycle, TactileArray):
    """TakkTile taxels on a :class:`~hal.sim.world.SimWorld` (``SimTactileArray(config, world=world)``)."""

    config_class = SimTactileConfig

    def __init__(self, config: SimTactileConfig | None = None, *, world: SimWorld) -> None:
        self.config = config if config is not None else SimTactileConfig()
        self.world = world
        self._layout: TaxelLayout = load_layout(self.config.layout) if self.config.layout else world.layout
        # a layout other than the world's (the hand's URDF) places its taxels from its own URDF's frames: the links are the
        # same in every generated URDF, so any shipped layout can be read on any hand (layout studies, hal/layout.py)
        self._own_frames: tuple[tuple[str, ...], NDArray[np.float64]] | None = None
        if self._layout.layout_id != world.layout.layout_id:
            self._own_frames = taxel_frames(self._layout)
            log.info("%s: layout %s on a hand built with %s: taxel frames from %s", self, self._layout.layout_id,
                     world.layout.layout_id, self._layout.urdf)
        n = self._layout.n_taxels
        names = self._layout.names()
        unknown = [c for c in self.config.dead_cells if c not in names]
        if unknown:
            raise ConfigError("dead_cells", f"no taxels {unknown} in layout {self._layout.layout_id}")
        self._present = np.array([name not in self.config.dead_cells for name in names], dtype=bool)
        c = self.config
        dev_rng = np.random.default_rng([c.coefficient_seed, 0x7AC7])
        self.coefficients = mpl115a2.make_cell_coefficients(n, seed=c.coefficient_seed)
        self._coeff = mpl115a2.stack_coefficients(self.coefficients)
        self._preload = dev_rng.uniform(c.preload_kpa[0], c.preload_kpa[1], n)
        self._temp = c.temperature_c + dev_rng.normal(0.0, c.temperature_spread_c, n)
        self._patch_area = c.patch_length_m * c.patch_width_m
        self.processor = TaxelProcessor(self._layout, self.coefficients, c.processing)
        self._connected = False
        self._pads: list[_Pad] = []
        self._rng = np.random.default_rng(0)
        self._drift = np.zeros(n)
        self._seq = 0
        self._last_sample_t: float | None = None
        self._last_frame: TactileFrame | None = None
        self.last_forces_n = np.zeros(n)  # ground truth of the last sample: normal force on each taxel's patch
        self.last_contact_bodies: list[set[int]] = [set() for _ in range(n)]  # which bodies pressed each patch

    def __str__(self) -> str:
        return f"SimTactileArray({self.config.name}, {self._layout.layout_id})"

    @property
    def layout(self) -> TaxelLayout:
        return self._layout

    # --- lifecycle -------------------------------------------------------------------------------------------------------

    def _on_connect(self) -> None:
        self._on_reset()

    def _on_reset(self) -> None:
        hand = self.world.hand
        assert hand is not None
        pads: list[_Pad] = []
        by_link: dict[str, list[int]] = {}
        for t in self._layout.taxels:
            by_link.setdefault(t.link, []).append(t.index)
        T_link_taxel = hand.T_link_taxel if self._own_frames is None else self._own_frames[1]
        missing = [link for link in by_link if link not in hand.links]
        if missing:
            raise ConfigError("layout", f"layout {self._layout.layout_id} puts taxels on {missing}, which the hand has not")
        for link, idx in by_link.items():
            T_pad = T_link_taxel[idx[0]]
            inv = np.linalg.inv(T_pad)
            local = np.stack([inv @ T_link_taxel[i] for i in idx])
            pads.append(_Pad(link=link, taxels=np.array(idx), T_link_pad=T_pad, x_m=local[:, 0, 3], y_m=local[:, 1, 3]))
        self._pads = pads
        seed = 0 if self.world.seed is None else self.world.seed
        self._rng = np.random.default_rng([seed & 0xFFFFFFFF, self.config.coefficient_seed, 0x7AC7])
        self._drift = np.zeros(self._layout.n_taxels)
        self._last_sample_t = None
        self.processor.reset()
        k = self.config.tare_frames_on_reset
        if k > 0:
            padc, tadc = zip(*(self._counts(np.zeros(self._layout.n_taxels), 0.0) for _ in range(k)), strict=True)
            self.processor.tare_raw(np.stack(padc), np.stack(tadc), np.broadcast_to(self._present, (k, self._layout.n_taxels)))

    # --- the sensor model ------------------------------------------------------------------------------------------------

    def patch_forces(self) -> tuple[NDArray[np.float64], list[set[int]]]:
        """Normal force (N) on each taxel's patch from the last physics step, and the bodies pressing each patch."""
        c = self.config
        n = self._layout.n_taxels
        forces = np.zeros(n)
        bodies: list[set[int]] = [set() for _ in range(n)]
        hand = self.world.hand
        assert hand is not None
        groups: dict[tuple[str, int], list[tuple[NDArray[np.float64], NDArray[np.float64]]]] = {}
        pad_links = {p.link for p in self._pads}
        for ct in self.world.hand_contacts(touching_within_m=c.touching_within_m):
            if ct.link in pad_links:
                groups.setdefault((ct.link, ct.other), []).append((ct.point_world, ct.force_on_link_n))
        if not groups:
            return forces, bodies
        half_l, half_w = c.patch_length_m / 2.0, c.patch_width_m / 2.0
        spread = c.contact_spread_m
        for pad in self._pads:
            keys = [k for k in groups if k[0] == pad.link]
            if not keys:
                continue
            T_w_pad = hand.link_pose(pad.link) @ pad.T_link_pad
            R, o = T_w_pad[:3, :3], T_w_pad[:3, 3]
            for key in keys:
                pts = np.array([p for p, _ in groups[key]])
                f = np.array([fv for _, fv in groups[key]])
                local = (pts - o) @ R
                fn = -(f @ R[:, 2])  # force pressing into the pad (the pad's outward normal is its z)
                keep = (np.abs(local[:, 2]) <= c.pad_tolerance_m) & (fn >= 0.0)
                total = float(fn[keep].sum())
                if total <= 0.0:
                    continue
                x0, x1 = local[keep, 0].min() - spread, local[keep, 0].max() + spread
                y0, y1 = local[keep, 1].min() - spread, local[keep, 1].max() + spread
                area = (x1 - x0) * (y1 - y0)
                ox = np.clip(np.minimum(x1, pad.x_m + half_l) - np.maximum(x0, pad.x_m - half_l), 0.0, None)
                oy = np.clip(np.minimum(y1, pad.y_m + half_w) - np.maximum(y0, pad.y_m - half_w), 0.0, None)
                share = total * ox * oy / area
                forces[pad.taxels] += share
                for i, s in zip(pad.taxels, share, strict=True):
                    if s > 0:
                        bodies[int(i)].add(key[1])
        return forces, bodies

    def _counts(self, forces_n: NDArray[np.float64], dt_s: float) -> tuple[NDArray[np.uint16], NDArray[np.uint16]]:
        c = self.config
        n = self._layout.n_taxels
        if dt_s > 0 and c.drift_kpa_per_sqrt_s > 0:
            self._drift += self._rng.normal(0.0, c.drift_kpa_per_sqrt_s * np.sqrt(dt_s), n)
        kpa = (c.ambient_kpa + self._preload + self._drift + c.transmission * forces_n / self._patch_area / 1000.0
               + self._rng.normal(0.0, c.noise_kpa, n))
        temp = self._temp + self._rng.normal(0.0, c.temperature_noise_c, n)
        tadc = np.asarray(mpl115a2.tadc_for_temperature(temp), dtype=np.uint16)
        padc = np.asarray(mpl115a2.padc_for_pressure(kpa, tadc, self._coeff), dtype=np.uint16)
        return padc, tadc

    def _sample(self, forces_n: NDArray[np.float64] | None = None) -> TactileFrame:
        now = self.world.time_s
        dt = 0.0 if self._last_sample_t is None else max(0.0, now - self._last_sample_t)
        self._last_sample_t = now
        if forces_n is None:
            forces, bodies = self.patch_forces()
        else:
            forces, bodies = np.asarray(forces_n, dtype=np.float64), [set() for _ in range(self._layout.n_taxels)]
        self.last_forces_n, self.last_contact_bodies = forces, bodies
        padc, tadc = self._counts(forces, dt)
        self._seq += 1
        frame = self.processor.process(np.where(self._present, padc, 0), np.where(self._present, tadc, 0), self._present,
                                       timestamp_s=now, seq=self._seq)
        self._last_frame = frame
        return frame

    def sample_forces(self, forces_n: NDArray[np.float64]) -> TactileFrame:
        """A frame as if ``forces_n`` (N, one per taxel in layout order) pressed the patches now, instead of the physics'
        contacts: the rest of the chain (noise, drift, counts, array logic) is the same. For tests and sensor studies."""
        self._require_connected()
        f = np.asarray(forces_n, dtype=np.float64)
        if f.shape != (self._layout.n_taxels,) or not np.all(np.isfinite(f)) or np.any(f < 0):
            raise ConfigError("forces_n", f"expected {self._layout.n_taxels} finite forces >= 0, got shape {f.shape}")
        return self._sample(f)

    # --- TactileArray interface ------------------------------------------------------------------------------------------

    def read(self, *, timeout_s: float = 0.1) -> TactileFrame:
        """The next sample (stepping the world to the next sample time if it is not there yet)."""
        self._require_connected()
        period = 1.0 / self.config.sample_rate_hz
        if self._last_sample_t is not None:
            due = self._last_sample_t + period
            wait = due - self.world.time_s
            if wait > timeout_s + 1e-9:
                raise DeviceTimeoutError(f"the next sample is {wait:.3f} s away, beyond the timeout {timeout_s} s", device=str(self))
            if wait > 1e-9:
                self.world.step(max(1, int(np.ceil(wait / self.world.dt - 1e-6))))
        return self._sample()

    def tare(self, *, n_frames: int = 100, timeout_s: float = 5.0) -> None:
        self._require_connected()
        if n_frames < 1:
            raise ConfigError("n_frames", "must be >= 1")
        need = n_frames / self.config.sample_rate_hz
        if need > timeout_s + 1e-9:
            raise DeviceTimeoutError(f"{n_frames} frames take {need:.2f} s at {self.config.sample_rate_hz} Hz, beyond {timeout_s} s",
                                     device=str(self))
        frames = [self.read(timeout_s=timeout_s) for _ in range(n_frames)]
        self.processor.tare(frames)

    def latest(self, *, max_age_s: float = 0.05) -> TactileFrame:
        """A sample of the current state (the sim's sensor is always live, so it is never stale)."""
        self._require_connected()
        return self._sample()


__all__ = ["SimTactileArray"]
