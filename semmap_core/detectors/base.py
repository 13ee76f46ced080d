"""The detector interface (the set that runs several on one frame is in ``detector_set.py``)."""
from __future__ import annotations

from abc import ABC, abstractmethod

from ..frame import Detection, Frame


class Detector(ABC):
    """A box detector on the colour image (or, for some, the depth).

    ``detect`` returns a list for every frame, empty when nothing is seen: the map needs the
    frame's time even without detections to count misses.
    """

    name: str = "detector"

    @abstractmethod
    def detect(self, frame: Frame) -> list[Detection]:
        ...

    def close(self) -> None:
        """Release sessions or threads."""
