"""Fast frames of an env's state: the static picture of `rotpen.animate.Scene` (floor, motor,
dial faces, voltage scale) is drawn once by matplotlib; each frame then rasterizes only what
moves (the arm and the pendulum with their shadows, the dial hands and the voltage bar) with
anti-aliased NumPy strokes onto a copy of it, in the painter's order the Scene uses."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..animate import _ARM, _MOTOR, _PEND, _SHADOW, Scene, geometry
from ..params import Params


def _rgb(color: str) -> np.ndarray:
    from matplotlib.colors import to_rgb

    return np.array(to_rgb(color), np.float32) * 255.0


class FastScene:
    """`frame(t, theta, alpha, u)`: an (height, width, 3) uint8 picture of one state."""

    def __init__(self, params: Params | None = None, title: str | None = None, width: int = 480,
                 height: int = 360) -> None:
        s = Scene(params, width, height, title=title)
        self.scene = s
        self.height = height
        px = s.fig.dpi / 72.0  # pixels per point
        self.widths = {"arm": s.arm.get_linewidth() * px, "pend": s.pend.get_linewidth() * px,
                       "shadow_arm": s.shadow_arm.get_linewidth() * px,
                       "shadow_pend": s.shadow_pend.get_linewidth() * px,
                       "bob": s.bob.get_markersize() * px, "hand": s.dials["theta"][0].get_linewidth() * px,
                       "motor": 16 * px}
        self.colors = {"arm": _rgb(_ARM), "pend": _rgb(_PEND), "shadow": _rgb(_SHADOW), "motor": _rgb(_MOTOR),
                       "pivot": _rgb("0.2"), "bar": _rgb("#6a6a6a")}
        # The static picture: the Scene with its moving parts hidden.
        for hand, text in s.dials.values():
            hand.set_visible(False)
            text.set_visible(False)
        for artist in (s.arm, s.pend, s.bob, s.shadow_arm, s.shadow_pend, s.volts, s.volts_text, s.clock,
                       s.mode):
            artist.set_visible(False)
        s.canvas.draw()
        self.background = np.asarray(s.canvas.buffer_rgba())[..., :3].copy()
        self._to_px = s.ax.transData
        self._dial_px = {k: s.dials[k][0].axes.transData for k in s.dials}
        self._bar_px = s.volts.axes.transData
        self.v_max = s.v_max
        self._motor = self._px(s.ax.transData, s._xy(np.array([[0, 0, 0], [0, 0, s.h]]))).tolist()

    def _px(self, transform, xy: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        pts = transform.transform(np.column_stack(xy))
        pts[:, 1] = self.height - pts[:, 1]
        return pts

    def _stroke(self, img: np.ndarray, p0, p1, width: float, color: np.ndarray, round_caps: bool = True) -> None:
        """An anti-aliased stroke of `width` pixels from p0 to p1 (round caps, or butt ones)."""
        (x0, y0), (x1, y1) = p0, p1
        r = width / 2.0
        h, w, _ = img.shape
        xa, xb = int(max(0, np.floor(min(x0, x1) - r - 1))), int(min(w, np.ceil(max(x0, x1) + r + 1)))
        ya, yb = int(max(0, np.floor(min(y0, y1) - r - 1))), int(min(h, np.ceil(max(y0, y1) + r + 1)))
        if xa >= xb or ya >= yb:
            return
        xs = np.arange(xa, xb, dtype=np.float32)[None, :] + 0.5
        ys = np.arange(ya, yb, dtype=np.float32)[:, None] + 0.5
        dx, dy = x1 - x0, y1 - y0
        length2 = dx * dx + dy * dy
        if length2 > 0:
            t = ((xs - x0) * dx + (ys - y0) * dy) / length2
            if round_caps:
                t = np.clip(t, 0.0, 1.0)
            dist = np.hypot(xs - (x0 + t * dx), ys - (y0 + t * dy))
            if not round_caps:
                dist = np.where((t < 0) | (t > 1), np.inf, dist)
        else:
            dist = np.hypot(xs - x0, ys - y0)
        cover = np.clip(r + 0.5 - dist, 0.0, 1.0)[..., None]
        region = img[ya:yb, xa:xb]
        region[:] = (region * (1.0 - cover) + color * cover).astype(np.uint8)

    def frame(self, t: float, theta: float, alpha: float, u: float | None = None) -> np.ndarray:
        """The picture of the state (theta, alpha) at time t (and the voltage u, if given) as
        an RGB array, drawn onto a copy of the background made once."""
        s, c, w = self.scene, self.colors, self.widths
        img = self.background.copy()
        g = geometry(theta, alpha, s.l_r, s.l_p, s.h)
        pivot, tip, end = g["pivot"], g["tip"], g["end"]
        floor = np.array([1.0, 1.0, 0.0])
        pts = self._px(self._to_px, s._xy(np.stack([pivot, tip, end, pivot * floor, tip * floor, end * floor])))
        self._stroke(img, pts[3], pts[4], w["shadow_arm"], c["shadow"])
        self._stroke(img, pts[4], pts[5], w["shadow_pend"], c["shadow"])
        toward = s.basis[2]
        depth_arm, depth_pend = (pivot + tip) @ toward / 2, (tip + end) @ toward / 2
        links = sorted([(depth_arm, "arm"), (depth_pend, "pend")])
        # Behind the motor (depth < 0) first, then the motor over them, then the nearer ones.
        for behind in (True, False):
            if not behind:
                self._stroke(img, *self._motor, w["motor"], c["motor"], round_caps=False)
            for depth, name in links:
                if (depth <= 0) != behind:
                    continue
                if name == "arm":
                    self._stroke(img, pts[0], pts[1], w["arm"], c["arm"])
                else:
                    self._stroke(img, pts[1], pts[2], w["pend"], c["pend"])
                    self._stroke(img, pts[2], pts[2], w["bob"], c["pend"])
        self._stroke(img, pts[0], pts[0], 5 * s.fig.dpi / 72.0, c["pivot"])
        for key, (hx, hy), color in (("theta", (np.cos(theta), np.sin(theta)), c["arm"]),
                                     ("alpha", (np.sin(alpha), np.cos(alpha)), c["pend"])):
            hand = self._px(self._dial_px[key], (np.array([0.0, hx]), np.array([0.0, hy])))
            self._stroke(img, hand[0], hand[1], w["hand"], color)
        if u is not None and np.isfinite(u) and u != 0:
            frac = float(np.clip(u / self.v_max, -1, 1))
            a, b = self._px(self._bar_px, (np.array([0.0, frac]), np.array([0.5, 0.5])))
            corner = self._px(self._bar_px, (np.array([0.0]), np.array([0.0])))[0]
            self._stroke(img, a, b, 2 * abs(corner[1] - a[1]), c["bar"], round_caps=False)
        return img


class Renderer:
    """Frames of an env's state (`rotpen.envs.render.FastScene`, the picture of
    `rotpen.animate`), shown in a window for 'human'. The window opens at the first frame
    shown; where none can open (no display), that is said once and showing does nothing."""

    def __init__(self, params: Params, mode: str, title: str, dt: float) -> None:
        self.mode = mode
        self.window: Any = None
        self.window_error: str | None = None
        self.scene = FastScene(params, title=title)
        self.dt = dt
        self.last = 0.0

    def frame(self, t: float, x: np.ndarray, u: float) -> np.ndarray:
        """The picture of state `x` with voltage `u` at time `t`."""
        return self.scene.frame(t, float(x[0]), float(x[1]), u)

    def show(self, t: float, x: np.ndarray, u: float) -> None:
        """Shows the frame in the window, no faster than real time."""
        import time

        import gymnasium as gym

        if self.window is None and self.window_error is None:
            from ..animate import Window

            try:
                self.window = Window(self.scene.scene.fig.texts[0].get_text() if self.scene.scene.fig.texts
                                     else "rotpen")
            except RuntimeError as e:
                self.window_error = str(e)
                gym.logger.warn(f"{e}; render_mode='human' shows nothing on this machine (nothing else changes)")
        if self.window is None:
            return
        self.window.show(self.frame(t, x, u))
        # No faster than real time.
        wait = self.dt - (time.perf_counter() - self.last)
        if wait > 0:
            time.sleep(wait)
        self.last = time.perf_counter()

    def close(self) -> None:
        """Closes the window."""
        if self.window is not None:
            self.window.close()
            self.window = None
