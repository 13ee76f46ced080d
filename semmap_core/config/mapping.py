"""Config sections of tracking, segmentation, association, persistence and semantics."""
from __future__ import annotations

from typing import Literal

from pydantic import Field

from ._fields import Section, param


class TrackingConfig(Section):
    max_age: int = param(1, "Frames a SORT track survives without a matching detection", ge=0, le=100, step=1)
    min_hits: int = param(3, "Consecutive hits before a SORT track is confirmed", ge=0, le=100, step=1)
    iou_threshold: float = param(0.3, "Smallest IoU to associate a detection with a track", ge=0.0, le=1.0,
                                 step=0.01)


class SegmentationConfig(Section):
    voxel_size: float = param(0.05, "Voxel grid leaf size for down-sampling (paper 0.05 m)", ge=0.005, le=1.0,
                              unit="m", step=0.005)
    cluster_tolerance: float = param(0.1, "Euclidean clustering distance (single linkage, strict <)",
                                     ge=0.005, le=2.0, unit="m", step=0.005)
    min_cluster_size: int = param(3, "Smallest cluster kept", ge=1, le=100000, unit="points", step=1)
    max_cluster_size: int = param(100000, "Largest cluster kept", ge=1, le=10**7, unit="points", step=100)
    score_weight: float = param(0.75, "w in eq. 1: weight of cluster size against closeness to the box centre",
                                ge=0.0, le=1.0, step=0.01)
    max_range: float = param(5.0, "Detections whose object is farther than this are dropped (paper 5 m)",
                             ge=0.1, le=50.0, unit="m", step=0.1)
    range_margin: float = param(0.5, "A kept detection's points are taken up to max_range plus this, so an object "
                                     "whose centre is in range is not cut at the range sphere (0 = the paper's cut)",
                                ge=0.0, le=10.0, unit="m", step=0.1)
    max_box_pixels: int = param(8192, "Large boxes are sampled on a pixel grid to about this many depth pixels "
                                      "(0 = every pixel, as the paper)", ge=0, le=10**7, unit="px", step=256)
    working_width: int = param(640, "Boxes are sampled every round(image width / this) pixels at least, so a wider "
                                    "image costs what one this wide does (0 = every pixel)", ge=0, le=10000,
                               unit="px", step=32)
    far_fraction: float = param(0.5, "A detection is dropped as beyond max_range when more than this fraction of its "
                                     "box's valid depth is (1 = only when all of it is)", ge=0.0, le=1.0, step=0.05)
    center_window: float = param(0.1, "Window around the 2D box centre, as a fraction of the box size, "
                                      "whose points give the box's 3D centre", ge=0.01, le=1.0, step=0.01)
    ground_removal: bool = Field(True, description="Remove the supporting (floor) plane, fitted once per frame by "
                                                   "RANSAC, from every box before clustering (not in the paper: floor "
                                                   "pixels in a box link to the legs and win eq. 1 on size)")
    ground_axis: Literal["camera", "+x", "-x", "+y", "-y", "+z", "-z"] = Field(
        "camera", description="Which way is up for the floor plane: 'camera' = the camera's image-up axis (any world "
                              "frame; the camera must be roughly upright), or the world axis that points up when the "
                              "recording's world frame is gravity-aligned (simulator: +z)")
    ground_max_tilt: float = param(35.0, "Largest angle between the floor plane's normal and the up direction",
                                   ge=0.0, le=90.0, unit="deg", step=1.0)
    ground_distance: float = param(0.04, "Floor plane inlier distance; points this close to the floor (or below) "
                                         "are removed", ge=0.001, le=0.5, unit="m", step=0.005)
    ground_min_fraction: float = param(0.1, "Smallest fraction of the frame's depth samples on the floor plane for "
                                            "it to be used (below, RANSAC also finds bands across two planes)",
                                       ge=0.0, le=1.0, step=0.01)
    floor_jump: float = param(0.3, "A frame's floor plane this much above the floor seen so far is a table top or a "
                                   "counter: the known floor is used instead (needs poses)", ge=0.01, le=5.0,
                              unit="m", step=0.05)
    floor_max_turn: float = param(3.0, "A frame's floor plane tilted more than this from the floor seen so far is not "
                                       "used (needs poses)", ge=0.1, le=90.0, unit="deg", step=0.5)
    floor_reset: int = param(5, "This many fits in a row that agree with each other but are refused for their tilt "
                                "replace the floor seen so far", ge=1, le=1000, unit="frames", step=1)
    context_margin: float = param(0.1, "Context ring: the box is grown by this fraction of its size on each side "
                                       "and the ring's points clustered too, to see which clusters carry on past the "
                                       "box (0 = off, the paper)", ge=0.0, le=1.0, step=0.01)
    context_min_px: float = param(4.0, "Smallest width of the context ring", ge=1.0, le=100.0, unit="px", step=1.0)
    continuation_penalty: float = param(0.3, "Subtracted from eq. 1's score of a cluster that carries on past the box "
                                             "as far as the background does (scaled by how far it does)",
                                        ge=0.0, le=2.0, step=0.05)
    split_touching: bool = Field(True, description="Two objects linked into one cluster (chairs side by side, a plant "
                                                  "beside a couch): where two detections' boxes overlap, each "
                                                  "segment's points there go to the segment whose points outside the "
                                                  "overlap reach them first along the cloud; runs before exclusive "
                                                  "(not in the paper)")
    exclusive: bool = Field(True, description="One cluster, one object: when two detections (boxes not nearly "
                                              "equal) chose the same cluster, the one whose box fits it best keeps it "
                                              "and the other is dropped (not in the paper)")
    same_box_iou: float = param(0.7, "exclusive: two detections whose boxes overlap by more than this IoU are one "
                                     "object under two classes and do not compete for a cluster",
                                ge=0.0, le=1.0, step=0.05)
    trim_above_top: bool = Field(True, description="Remove from a table's segment what stands on its top "
                                                    "(classes.TOP_CLASSES; not in the paper)")
    top_min_height: float = param(0.3, "trim_above_top: a table's top is the most populated height band higher than "
                                       "this above the floor", ge=0.0, le=3.0, unit="m", step=0.05)
    top_band: float = param(0.02, "trim_above_top: height band width in which the top is looked for",
                            ge=0.005, le=0.5, unit="m", step=0.005)
    size_prior: bool = Field(False, description="Pass over clusters longer than the detected class can be "
                                                "(classes.MAX_EXTENT) when another cluster fits (not in the paper: "
                                                "a table top wins eq. 1 in the box of a chair behind it)")
    size_prior_scale: float = param(1.0, "size_prior: the class limits are multiplied by this", ge=0.1, le=10.0,
                                    step=0.05)


class AssociationConfig(Section):
    max_distance: float = param(1.0, "Largest distance between a detection and a map object to associate "
                                     "(paper 1.0 m)", ge=0.0, le=10.0, unit="m", step=0.05)
    min_iou: float = param(0.01, "Smallest 3D IoU of sizes to associate by class (paper 0.01)",
                           ge=0.0, le=1.0, step=0.01)
    expectation_range: float = param(5.0, "Objects farther than this from the camera are not expected to be seen",
                                     ge=0.1, le=50.0, unit="m", step=0.1)
    occlusion_margin: float = param(0.3, "An object is occluded (not expected) when the depth at its "
                                         "projection is nearer by more than this", ge=0.0, le=5.0, unit="m",
                                    step=0.05)
    class_rule: Literal["equal", "semantic"] = Field(
        "equal", description="Class compatibility: 'equal' (main paper) or 'semantic' (cosine similarity of class "
                             "distributions >= semantics.min_similarity; for a detector that often confuses classes)")
    min_visible_fraction: float = param(0.5, "An object is not expected when less than this fraction of its "
                                             "projected 3D box lies inside the image (not in the paper)",
                                        ge=0.0, le=1.0, step=0.05)
    min_expected_area: float = param(0.004, "An object is not expected when its projected 3D box covers less "
                                            "than this fraction of the image (too small to be detected; not in "
                                            "the paper)", ge=0.0, le=1.0, step=0.0005)
    track_class_check: bool = Field(True, description="Associate by tracking id only when the classes are "
                                                      "compatible too (paper: id and distance only; SORT's ids "
                                                      "jump between overlapping boxes of different classes)")
    distance_weight: float = param(0.5, "Association score = IoU of sizes - weight * distance / max_distance "
                                        "(paper 0: IoU only; separates neighbouring objects of one class and size)",
                                   ge=0.0, le=10.0, step=0.05)
    explained_by_map: float = param(0.8, "A static detection that associates with nothing starts no new object when "
                                         "this share of its points lies inside the box of a confirmed object of "
                                         "another class that saw half of its voxels before (that object seen through "
                                         "another detector's box; not in the paper; 0 = off)", ge=0.0, le=1.0,
                                    step=0.05)
    overlap_margin: float = param(-1.0, "By class (step 2), a static object and a detection associate only when "
                                        "their 3D boxes, each at its own centre, overlap or come this close (not in "
                                        "the paper, which lets a chair take its neighbour's detection within "
                                        "max_distance); -1 = off",
                                  ge=-1.0, le=5.0, unit="m", step=0.05)
    unsegmented_seen: bool = Field(True, description="An expected object inside the box of a compatible detection "
                                                     "that segmentation dropped is not missed (the detector saw it; "
                                                     "not in the paper)")
    behind_occluder: bool = Field(True, description="A detection left over that is of a confirmed object hidden "
                                                    "behind something nearer (its projected box matches the box, the "
                                                    "depth there is nearer) starts no object (not in the paper)")
    max_points: int = param(1000, "Map-frame points kept per object (voxel-downsampled, then evenly thinned)",
                            ge=0, le=100000, unit="points", step=100)
    box_rule: Literal["evidence", "mean"] = Field(
        "evidence", description="Static objects' box and position: 'mean' = the paper's weighted mean of the "
                                "detections' cluster centres and sizes; 'evidence' = the box of the voxels seen in "
                                "enough of the object's detections, position its centre (not in the paper)")
    evidence_fraction: float = param(0.2, "box_rule 'evidence': a voxel belongs to the object when at least this "
                                          "fraction of the best-seen voxel's detections saw it", ge=0.0, le=1.0,
                                     step=0.05)
    evidence_link: float = param(0.2, "box_rule 'evidence', floor known: the supported voxels' footprints are "
                                      "parted into single-linkage groups at this distance (<=) and the most-seen group "
                                      "is the object (a neighbour that came along in its clusters, or the old place "
                                      "of one that moved, is another group; not for support furniture such as "
                                      "tables); 0 keeps them all", ge=0.0, le=2.0, unit="m", step=0.05)
    max_voxels: int = param(4000, "box_rule 'evidence': voxels counted per object (the least seen are dropped)",
                            ge=10, le=10**6, unit="voxels", step=100)
    merge_duplicates: bool = Field(True, description="Merge two static objects of one class (semantic rule: class "
                                                     "distributions with cosine >= semantics.min_similarity) when each "
                                                     "one's centre lies inside the other's (shrunk) box (not in the "
                                                     "paper, which never joins a duplicate again)")
    duplicate_shrink: float = param(1.0, "merge_duplicates: the boxes are scaled by this before the containment test",
                                    ge=0.0, le=2.0, step=0.05)
    duplicate_inside: float = param(0.5, "merge_duplicates: two static objects of one class are also one when the "
                                         "smaller one's box lies this much (share of its volume) inside the other's "
                                         "(a piece of an object mapped again beside it); never when the "
                                         "over-segmentation merge has seen them apart; 0 = off", ge=0.0, le=1.0,
                                    step=0.05)
    explained_fit: float = param(0.6, "explained_by_map: applies to segments filling their detection's box less than "
                                      "this (Segment.box_fit, IoU with the box)", ge=0.0, le=1.0, step=0.05)
    explained_seen: float = param(0.5, "explained_by_map: smallest share of the segment's voxels the other object "
                                       "saw before", ge=0.0, le=1.0, step=0.05)
    hidden_iou: float = param(0.3, "behind_occluder: smallest 2D IoU of the detection's box with the hidden object's "
                                   "projected box", ge=0.0, le=1.0, step=0.05)
    hidden_range: float = param(2.0, "behind_occluder: hidden objects are looked for up to this x expectation_range",
                                ge=0.0, le=10.0, step=0.1)
    back_in_place: float = param(0.5, "A dynamic object seen static again keeps its voxel evidence when at least "
                                      "this share of the detection's voxels were seen by it (not in the paper)",
                                 ge=0.0, le=1.0, step=0.05)
    unsegmented_depth_margin: float = param(0.1, "unsegmented_seen: the depth seen at the object's centre may lie at "
                                                 "most this far behind it (farther: the place is empty, still a miss)",
                                            ge=0.0, le=5.0, unit="m", step=0.05)
    depth_window: int = param(2, "Half-width of the window whose valid depth median is read at an object's projected "
                                 "centre (expectation's occlusion test, behind_occluder)", ge=0, le=20, unit="px",
                              step=1)


class PersistenceConfig(Section):
    static_rate: float = param(0.001, "Exponential survival prior rate of static objects (paper 0.001)",
                               ge=0.0, le=100.0, unit="1/s", step=0.0005)
    dynamic_rate: float = param(1.5, "Exponential survival prior rate of dynamic objects (paper 1.5)",
                                ge=0.0, le=100.0, unit="1/s", step=0.05)
    prior: Literal["exponential", "log_uniform"] = Field(
        "exponential", description="Survival prior: exponential (paper) or log-uniform general purpose")
    p_false_alarm: float = param(0.3, "P_F: probability of a detection when the object is absent (paper 0.3)",
                                 ge=0.0, le=1.0, step=0.01)
    p_miss: float = param(0.6, "P_M: probability of missing a present object (paper 0.6)", ge=0.0, le=1.0,
                          step=0.01)
    p_miss_empty: float = param(0.3, "P_M of a miss where the depth image shows the space behind empty_fraction of "
                                     "a static object's points off the floor: the place is empty (not in the paper; "
                                     "= p_miss turns it off)",
                                ge=0.0, le=1.0, step=0.01)
    empty_fraction: float = param(0.8, "p_miss_empty: share of the object's points in view that must see depth "
                                       "beyond them by empty_margin", ge=0.0, le=1.0, step=0.05)
    empty_margin: float = param(0.15, "p_miss_empty / presence_fraction: depth farther than a point by more than "
                                      "this sees the space behind it, nearer within it its surface", ge=0.0, le=2.0,
                                unit="m", step=0.05)
    empty_min_points: int = param(10, "p_miss_empty / presence_fraction: fewest points in view (and on their "
                                      "surface, for presence) the depth must say something about", ge=1, le=10000,
                                  unit="points", step=1)
    empty_floor: float = param(0.1, "p_miss_empty / presence_fraction: points within this of the floor are left "
                                    "out (the floor under a removed object still shows)", ge=0.0, le=1.0, unit="m",
                               step=0.05)
    presence_fraction: float = param(0.5, "A confirmed static object missed by the detector while at least this "
                                          "fraction of its stored points in view that the depth image shows either on "
                                          "their surface or with the space behind them are on their surface is not missed (the detector failed, not the object; not in the "
                                          "paper); 0 = off", ge=0.0, le=1.0, step=0.05)
    presence_min_rate: float = param(0.1, "presence_fraction applies to objects detected in at least this fraction "
                                          "of the frames they were expected in (a false detection's surface is in "
                                          "place too, but the detector stops reporting it)", ge=0.0, le=1.0,
                                     step=0.01)
    delete_below: float = param(0.5, "Objects whose persistence probability falls below this are deleted",
                                ge=0.0, le=1.0, step=0.01)
    log_uniform_span: float = param(100.0, "Log-uniform prior: rates range over [rate / span, rate * span]",
                                    ge=1.01, le=1e6, step=1.0)
    confirm_updates: int = param(4, "Associations before a new object is reported in the map (paper 1)", ge=1,
                                 le=100, step=1)
    confirm_updates_dynamic: int = param(1, "Associations before a new dynamic object is reported (paper 1): a "
                                            "false mover is gone within a second by the dynamic prior anyway",
                                         ge=1, le=100, step=1)
    tentative_misses: int = param(2, "An object not yet confirmed is dropped after this many expected misses "
                                     "in a row (not in the paper)", ge=1, le=1000, unit="frames", step=1)


class SemanticsConfig(Section):
    """Nakajima & Saito's class probabilities per object (eq. 4) and over-segmentation merge (eqs. 5-8)."""

    sigma_low: float = param(0.24, "sigma_low (eq. 2): detections whose top score is at most this do not "
                                   "update an object's class probabilities (paper 0.24)", ge=0.0, le=1.0, step=0.01)
    sigma_high: float = param(0.6, "sigma_high (eq. 5): only detections scoring above this vote for merging "
                                   "two map objects (paper 0.6)", ge=0.0, le=1.0, step=0.01)
    sigma_same: float = param(0.9, "sigma_same (eq. 6): fraction of an object's rendered pixels that must lie "
                                   "inside the box for it to count as part of the boxed object (paper 0.9)",
                              ge=0.0, le=1.0, step=0.01)
    sigma_merge: int = param(10, "sigma_merge: frames in which a pair must share a box before it is merged "
                                 "(merge when the count exceeds this; paper 10)", ge=0, le=10000, unit="frames",
                             step=1)
    merge_distance: float = param(
        4.0, "sigma_dist (eq. 8) in voxels of segmentation.voxel_size: the pair's closest stored points must be "
             "nearer than this many voxels. Paper 2 cm = ~2 surfel spacings beyond where its segmentation splits "
             "(touching pieces); ours splits at gaps over cluster_tolerance (0.1 m = 2 voxels), so 2 + 2 = 4 voxels "
             "(20 cm at 5 cm)", ge=0.0, le=40.0, unit="voxels", step=0.1)
    min_similarity: float = param(
        0.25, "association.class_rule = 'semantic': smallest cosine similarity of the object's and the detection's "
              "class distributions for them to be associated", ge=0.0, le=1.0, step=0.01)
    merge_enabled: bool = Field(True, description="Merge map objects that keep appearing inside one detection box "
                                                  "(over-segmentation merge, eqs. 5-8)")
    merge_class_check: bool = Field(
        True, description="Merge only objects whose class distributions are both similar (merge_similarity) to the "
                          "box's: keeps a cup on a table from merging with the table (not in the paper)")
    merge_similarity: float = param(
        0.5, "merge_class_check: smallest cosine similarity of each object's class distribution to the box's for "
              "the pair to be counted", ge=0.0, le=1.0, step=0.01)
    merge_weak_fraction: float = param(
        0.4, "merge_class_check: an object whose class differs from the box's still pairs with a class-similar "
             "object of the box when its Gamma is below this fraction of that object's and their 3D boxes overlap "
             "(merge_weak_iou): the same thing mapped twice, once from a few wrong segmentations (a chair object "
             "made of a table's top); 0 = off", ge=0.0, le=1.0, step=0.05)
    merge_weak_iou: float = param(
        0.3, "merge_weak_fraction: smallest 3D-box IoU of a weak object and the class-similar one it pairs with "
             "(without it the cups and laptops on a table pair with the table); 0 = any overlap",
        ge=0.0, le=1.0, step=0.05)
    merge_weak_inside: float = param(
        0.8, "merge_weak_fraction: a weak object whose 3D box lies this much (share of its volume) inside the box of "
             "a class-similar object also pairs with it, unless that object is support furniture "
             "(classes.SUPPORT_CLASSES: cups stand on tables): the top of a chair's back taken for a plant lies "
             "inside the chair's box but overlaps it little; 0 = off",
        ge=0.0, le=1.0, step=0.05)
    merge_apart: int = param(
        2, "Frames in which two objects were updated by two detections of similar classes (merge_similarity) "
           "whose boxes are apart (less than half of the smaller inside the other) before they are two objects "
           "that are never merged: a near table's box holds the table behind it; 0 = off (not in the paper)",
        ge=0, le=10000, unit="frames", step=1)
    apart_jump: float = param(
        0.5, "merge_apart: a static object whose box moved this far from where its apart counts began stands on "
             "something else now: those counts are forgotten", ge=0.0, le=10.0, unit="m", step=0.05)
    box_margin: float = param(
        0.05, "Eq. 7: a box of B_high is grown by this fraction of its width / height on each side before "
              "counting an object's label pixels inside it (detector boxes are noisy, the label image is coarse; "
              "paper 0, pixel-exact)", ge=0.0, le=0.5, step=0.01)
