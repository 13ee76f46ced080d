"""One class registry for every detector and the map.

Ids 0-79 are the COCO classes in the order YOLOX (and every COCO-trained detector) emits them.
semmap's own classes follow: the generic "moving object" of the motion detector and the
warehouse classes of the geometric detector and the simulator. A dynamic variant ("dynamic
person") is not a class: it is the ``dynamic`` flag on a detection or object plus the base class.
"""
from __future__ import annotations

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

# Furniture whose own top is a large horizontal surface that other things stand on (the
# segmentation's support split never removes it; the merge never takes in what lies in its box).
SUPPORT_CLASSES: tuple[str, ...] = ("dining table", "bed", "bench", "couch")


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
