"""``sim://SCENE?seed=3&frames=900`` — the simulator as a recording (the built-in default).

Options: ``seed`` (int, 0), ``frames`` (int, 900 = 30 s at 30 Hz), ``parts`` (0/1: chairs,
couches and benches built from disjoint parts), ``size`` (``WxH``, default 640x480), ``persons``
(count, default per scene), ``noise`` (0/1, default 1), ``layout`` (office: ``varied``, the default,
draws the object set per seed; ``fixed`` is the original office), ``drift`` (odometry-like pose
drift of that strength in the reported pose, truth unchanged; 0 = exact poses, the default).
Scenes: office (default), warehouse, stress.
"""
from __future__ import annotations

from collections.abc import Iterator
from urllib.parse import parse_qsl, urlsplit

from ..errors import RecordingError
from ..frame import Frame
from .base import Source, register

DEFAULT_URI = "sim://office"
_OPTIONS = {"seed", "frames", "parts", "size", "persons", "noise", "layout", "drift"}


def parse_sim_uri(uri: str) -> dict:
    """Simulator keyword arguments of a ``sim://`` URI; raises RecordingError naming the bad part."""
    from ..sim.scenes import SCENES

    parts = urlsplit(uri)
    if parts.scheme != "sim":
        raise RecordingError(uri, "not a sim:// URI")
    scene = (parts.netloc or parts.path.strip("/") or "office").lower()
    if scene not in SCENES:
        raise RecordingError(uri, f"unknown scene {scene!r}; scenes are {', '.join(SCENES)}")
    kwargs: dict = {"scene": scene}
    for key, value in parse_qsl(parts.query, keep_blank_values=True):
        if key not in _OPTIONS:
            raise RecordingError(uri, f"unknown option {key!r}; options are {', '.join(sorted(_OPTIONS))}")
        try:
            if key == "size":
                w, h = (int(x) for x in value.lower().split("x"))
                if not (16 <= w <= 4096 and 16 <= h <= 4096):
                    raise ValueError
                kwargs["width"], kwargs["height"] = w, h
            elif key == "layout":
                if value not in ("varied", "fixed") or (value == "varied" and scene != "office"):
                    raise ValueError
                kwargs[key] = value
            elif key == "drift":
                kwargs[key] = float(value)
                if not 0 <= kwargs[key] <= 100:
                    raise ValueError
            elif key in ("parts", "noise"):
                if value not in ("0", "1", "true", "false"):
                    raise ValueError
                kwargs[key] = value in ("1", "true")
            else:
                n = int(value)
                if n < (1 if key == "frames" else 0):
                    raise ValueError
                kwargs[key] = n
        except ValueError:
            raise RecordingError(uri, f"bad value {value!r} for option {key!r}") from None
    return kwargs


class SimulatedSource(Source):
    pose_source = "simulator"
    has_poses = True
    frame_rate = 30.0

    def __init__(self, uri: str):
        super().__init__()
        from ..sim import Simulator

        self.uri = uri
        self.sim = Simulator(**parse_sim_uri(uri))
        self.intrinsics = self.sim.intrinsics

    def __len__(self) -> int:
        return len(self.sim)

    def __iter__(self) -> Iterator[Frame]:
        return iter(self.sim)

    def frame(self, index: int) -> Frame:
        return self.sim.render(index)

    def info(self) -> dict:
        d = super().info()
        objs = self.sim.scene.objects
        d.update({"scene": self.sim.name, "seed": self.sim.seed, "objects": len(objs),
                  "dynamic_objects": sum(o.dynamic for o in objs),
                  "semi_static_events": sum((o.removed_at is not None) + (o.moved_at is not None) for o in objs),
                  "objects_with_parts": sum(o.has_parts for o in objs),
                  "depth_max_range_m": self.sim.scene.max_range})
        return d


register("sim", lambda uri: uri.startswith("sim://"), SimulatedSource,
         "simulated scenes with ground truth: sim://office|warehouse|stress?seed=N&frames=N&parts=1"
         "&layout=fixed&drift=1")
