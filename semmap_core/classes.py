"""One class registry for every detector and the map.

Ids 0-79 are the COCO classes in the order YOLOX (and every COCO-trained detector) emits them.
semmap's own classes follow: the generic "moving object" of the motion detector and the
warehouse classes of the geometric detector and the simulator. A dynamic variant ("dynamic
person") is not a class: it is the ``dynamic`` flag on a detection or object plus the base class.
"""
from __future__ import annotations

from typing import NamedTuple

COCO_CLASSES: tuple[str, ...] = (
    "person", "bicycle", "car", "motorcycle", "airplane", "bus", "train", "truck", "boat",
    "traffic light", "fire hydrant", "stop sign", "parking meter", "bench", "bird", "cat", "dog",
    "horse", "sheep", "cow", "elephant", "bear", "zebra", "giraffe", "backpack", "umbrella",
    "handbag", "tie", "suitcase", "frisbee", "skis", "snowboard", "sports ball", "kite",
    "baseball bat", "baseball glove", "skateboard", "surfboard", "tennis racket", "bottle",
    "wine glass", "cup", "fork", "knife", "spoon", "bowl", "banana", "apple", "sandwich", "orange",
    "broccoli", "carrot", "hot dog", "pizza", "donut", "cake", "chair", "couch", "potted plant",
    "bed", "dining table", "toilet", "tv", "laptop", "mouse", "remote", "keyboard", "cell phone",
    "microwave", "oven", "toaster", "sink", "refrigerator", "book", "clock", "vase", "scissors",
    "teddy bear", "hair drier", "toothbrush",
)

# Classes semmap adds after COCO. Appending keeps every existing id stable.
EXTRA_CLASSES: tuple[str, ...] = (
    "moving object",  # an unclassified motion detection
    "pallet", "rack", "gate", "forklift", "cardboard box", "unknown",
)

CLASS_NAMES: tuple[str, ...] = COCO_CLASSES + EXTRA_CLASSES
NUM_CLASSES = len(CLASS_NAMES)
_ID_OF = {name: i for i, name in enumerate(CLASS_NAMES)}

MOVING_OBJECT = _ID_OF["moving object"]
UNKNOWN = _ID_OF["unknown"]
PERSON = _ID_OF["person"]



class ClassTraits(NamedTuple):
    """What segmentation and the map know of a class besides its name."""

    max_extent: float | None = None  # m, longest plausible edge of its oriented box; None = not limited
    support: bool = False  # furniture others stand on: its box holds their objects
    has_top: bool = False  # its top is its highest surface: what stands on it is not part of it


# One row a class with known traits; classes not listed have the defaults. The extents are
# generous (an armchair, a large fridge, a long sofa): a cluster longer than its class can be is
# something the object stands against or behind (a table top in a chair's box, a wall, the floor).
TRAITS: dict[str, ClassTraits] = {
    "person": ClassTraits(2.2), "bench": ClassTraits(2.5, support=True), "chair": ClassTraits(1.1),
    "couch": ClassTraits(3.0, support=True), "potted plant": ClassTraits(2.0), "bed": ClassTraits(2.5, support=True),
    "dining table": ClassTraits(3.5, support=True, has_top=True), "toilet": ClassTraits(1.0), "tv": ClassTraits(2.0),
    "laptop": ClassTraits(0.6), "mouse": ClassTraits(0.2), "remote": ClassTraits(0.3), "keyboard": ClassTraits(0.7),
    "cell phone": ClassTraits(0.25), "microwave": ClassTraits(0.8), "oven": ClassTraits(1.2),
    "toaster": ClassTraits(0.5), "sink": ClassTraits(1.2), "refrigerator": ClassTraits(2.3), "book": ClassTraits(0.5),
    "clock": ClassTraits(0.7), "vase": ClassTraits(0.8), "bottle": ClassTraits(0.5), "wine glass": ClassTraits(0.35),
    "cup": ClassTraits(0.3), "bowl": ClassTraits(0.5), "teddy bear": ClassTraits(1.2), "backpack": ClassTraits(0.8),
    "handbag": ClassTraits(0.7), "suitcase": ClassTraits(1.0),
}

# Names derived from TRAITS for the stages that read one trait.
MAX_EXTENT: dict[str, float] = {n: t.max_extent for n, t in TRAITS.items() if t.max_extent is not None}
SUPPORT_CLASSES: tuple[str, ...] = tuple(n for n, t in TRAITS.items() if t.support)
TOP_CLASSES: tuple[str, ...] = tuple(n for n, t in TRAITS.items() if t.has_top)


def class_id(name: str) -> int:
    """Id of a class name; raises KeyError naming the class if it is not registered."""
    try:
        return _ID_OF[name]
    except KeyError:
        raise KeyError(f"unknown class {name!r}; known classes are semmap_core.classes.CLASS_NAMES") from None


def class_name(cid: int) -> str:
    return CLASS_NAMES[cid] if 0 <= cid < NUM_CLASSES else f"class {cid}"


def class_color(cid: int) -> tuple[int, int, int]:
    """A stable, well-spread RGB colour per class (golden-angle hue walk)."""
    import colorsys

    h = (cid * 0.618033988749895) % 1.0
    r, g, b = colorsys.hsv_to_rgb(h, 0.65, 0.95)
    return int(r * 255), int(g * 255), int(b * 255)


def max_extent_by_id() -> dict[int, float]:
    """``MAX_EXTENT`` keyed by class id."""
    return {class_id(name): v for name, v in MAX_EXTENT.items()}


def ids_of(names: tuple[str, ...]) -> frozenset[int]:
    """The class ids of ``names``."""
    return frozenset(class_id(n) for n in names)
