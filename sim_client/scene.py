"""Drawing a world from its geometry (``World.geometry``, plain data): the styles the studio page and
the episode videos share, positions out of states and options, and a small Pillow renderer of one
view with the overlays (demo, trail, the executed option, the other candidates coloured by the mask).

Nothing here names a world: every shape comes from the geometry, every colour from ``STYLE`` by the
shape's role (the studio page receives ``STYLE`` in its hello message, so page and video agree).
"""
from __future__ import annotations

from typing import Iterable, List, Optional, Sequence

import numpy as np

# fill / stroke per shape role and per overlay; None = not filled (or not stroked)
STYLE = {
    "background": "#fbfbf8",
    "roles": {
        "wall": {"fill": "#444444", "stroke": None},
        "blocked": {"fill": "#c0392b", "stroke": None, "alpha": 0.85},
        "forbidden": {"fill": "#c0392b", "stroke": "#c0392b", "alpha": 0.35},
        "table": {"fill": "#d9c7a7", "stroke": "#b39b72", "alpha": 0.6},
        "workspace": {"fill": None, "stroke": "#7f8c8d", "dash": True},
        "room": {"fill": "#ece4d8", "stroke": "#9a8f80"},
        "door": {"fill": "#f4f1ea", "stroke": None},
        "box": {"fill": "#8e7f6f", "stroke": None},
    },
    "start": "#27ae60",
    "goal": "#e74c3c",
    "demo": "#111111",
    "trail": "#2980b9",
    "option": "#f39c12",
    "feasible": "#16a085",
    "rejected": "#c0392b",
    "admitted": "#8e44ad",
}


def _index(geometry: dict) -> Optional[List[int]]:
    pos = geometry.get("position") or {}
    return list(pos["index"]) if pos.get("from") == "state" else None


def positions(geometry: dict, states, info: Optional[dict] = None) -> Optional[np.ndarray]:
    """(T, len(dims)) positions of a run of states (or of an option's planned observations), from
    the state's entries or from the recorded ``info`` entry, as the geometry says; None if neither."""
    idx = _index(geometry)
    if idx is not None:
        s = np.asarray(states)
        if s.ndim != 2 or s.shape[1] <= max(idx):
            return None
        return s[:, idx].astype(np.float64)
    key = (geometry.get("position") or {}).get("key")
    if info is not None and key in info:
        return np.asarray(info[key], dtype=np.float64).reshape(len(info[key]), -1)
    return None


def _rgba(color: str, alpha: float = 1.0) -> tuple:
    c = color.lstrip("#")
    return (int(c[0:2], 16), int(c[2:4], 16), int(c[4:6], 16), int(round(255 * alpha)))


class ViewRenderer:
    """One view of a geometry as a Pillow image ``width`` pixels wide (y upward as on the plots)."""

    def __init__(self, geometry: dict, view: int = 0, width: int = 360, margin: int = 6):
        self.g = geometry
        self.view = geometry["views"][view]
        self.axes = list(self.view["axes"])
        x0, y0, x1, y1 = (float(v) for v in self.view["bounds"])
        self.bounds = (x0, y0, x1, y1)
        self.margin = margin
        self.scale = (width - 2 * margin) / (x1 - x0)
        self.size = (int(width), int(round((y1 - y0) * self.scale)) + 2 * margin)
        self._base = self._draw_base()

    def px(self, pts) -> List[tuple]:
        """World positions (n, len(dims)) -> pixel coordinates of this view."""
        p = np.asarray(pts, dtype=np.float64).reshape(-1, len(self.g["dims"]))
        x0, y0, _, y1 = self.bounds
        u = self.margin + (p[:, self.axes[0]] - x0) * self.scale
        v = self.margin + (y1 - p[:, self.axes[1]]) * self.scale
        return list(zip(u.tolist(), v.tolist()))

    def _draw_base(self):
        from PIL import Image, ImageDraw

        img = Image.new("RGBA", self.size, _rgba(STYLE["background"]))
        draw = ImageDraw.Draw(img, "RGBA")
        for s in self.g.get("shapes", ()):
            if s.get("kind") != "box":
                continue
            st = STYLE["roles"].get(s.get("role"), {"fill": "#999999", "stroke": None})
            (ua, va), (ub, vb) = self.px([s["low"], s["high"]])
            box = [min(ua, ub), min(va, vb), max(ua, ub), max(va, vb)]
            if st.get("fill"):
                draw.rectangle(box, fill=_rgba(st["fill"], st.get("alpha", 1.0)))
            if st.get("stroke"):
                draw.rectangle(box, outline=_rgba(st["stroke"]), width=1)
        r = float(self.g.get("goal_radius", 0.0)) * self.scale
        if self.g.get("goal"):
            (gu, gv), = self.px([self.g["goal"]])
            draw.ellipse([gu - r, gv - r, gu + r, gv + r], outline=_rgba(STYLE["goal"]), width=2)
            draw.ellipse([gu - 3, gv - 3, gu + 3, gv + 3], fill=_rgba(STYLE["goal"]))
        if self.g.get("start"):
            (su, sv), = self.px([self.g["start"]])
            draw.ellipse([su - 4, sv - 4, su + 4, sv + 4], fill=_rgba(STYLE["start"]))
        return img

    def frame(self, demo=None, trail=None, option=None, candidates: Iterable = (), admitted: Iterable = (),
              title: str = ""):
        """The base map with, in drawing order: the admitted tokens' paths (faint), the candidates
        (``(path, feasible)`` pairs, thin: feasible green, rejected red), the demo (black),
        the trail (blue) and the executed option (orange, thick); a title line on top."""
        from PIL import ImageDraw

        img = self._base.copy()
        draw = ImageDraw.Draw(img, "RGBA")
        for path in admitted:
            draw.line(self.px(path), fill=_rgba(STYLE["admitted"], 0.18), width=1)
        for path, feasible in candidates:
            draw.line(self.px(path), fill=_rgba(STYLE["feasible" if feasible else "rejected"], 0.35), width=1)
        if demo is not None and len(demo) > 1:
            draw.line(self.px(demo), fill=_rgba(STYLE["demo"], 0.8), width=2)
        if trail is not None and len(trail) > 1:
            draw.line(self.px(trail), fill=_rgba(STYLE["trail"]), width=2)
        if option is not None and len(option) > 1:
            draw.line(self.px(option), fill=_rgba(STYLE["option"]), width=3)
        if trail is not None and len(trail):
            (u, v), = self.px(trail[-1:])
            draw.ellipse([u - 4, v - 4, u + 4, v + 4], fill=_rgba(STYLE["trail"]), outline=(255, 255, 255, 255))
        if title:
            from PIL import ImageFont

            try:
                font = ImageFont.load_default(size=11)      # Pillow >= 10.1: a scalable font
            except TypeError:
                font = ImageFont.load_default()
            draw.rectangle([0, 0, self.size[0], 15], fill=(255, 255, 255, 200))
            draw.text((4, 1), title, fill=(0, 0, 0, 255), font=font)
        return img


def side_by_side(images: Sequence, gap: int = 4):
    """Images left to right on one canvas (the views of one moment)."""
    from PIL import Image

    w = sum(i.size[0] for i in images) + gap * (len(images) - 1)
    h = max(i.size[1] for i in images)
    out = Image.new("RGBA", (w, h), (255, 255, 255, 255))
    x = 0
    for i in images:
        out.paste(i, (x, 0))
        x += i.size[0] + gap
    return out
