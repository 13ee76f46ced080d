"""Persistence wiring (Rosen et al.): each object's filter, updated with the live config's P_M
(``p_miss``, or ``p_miss_empty`` where the depth shows the place empty) and P_F, so a value tuned
while running applies to every object from the next frame on, not only to new ones."""
from __future__ import annotations

from ..config import PipelineConfig
from ..persistence import PersistenceFilter, make_filter
from .store import MapObject


def fresh_filter(cfg: PipelineConfig, dynamic: bool, t: float) -> PersistenceFilter:
    """A filter for an object of this type starting at ``t``, with no observation yet."""
    return make_filter(cfg.persistence, dynamic, t)


def new_filter(cfg: PipelineConfig, dynamic: bool, t: float) -> PersistenceFilter:
    """A filter for an object of this type, seeded with one detection at ``t``."""
    f = fresh_filter(cfg, dynamic, t)
    f.update(True, t, p_false_alarm=cfg.persistence.p_false_alarm)
    return f


def detected(o: MapObject, cfg: PipelineConfig, t: float) -> None:
    """A true update (a detection is evidence of presence, expected or not)."""
    pc = cfg.persistence
    o.persistence = o.filter.update_predict(True, t, p_miss=pc.p_miss, p_false_alarm=pc.p_false_alarm)


def missed(o: MapObject, cfg: PipelineConfig, t: float, empty: bool) -> None:
    """A false update: with ``p_miss_empty`` when the depth showed the place empty, else ``p_miss``."""
    pc = cfg.persistence
    o.persistence = o.filter.update_predict(False, t, p_miss=pc.p_miss_empty if empty else pc.p_miss,
                                            p_false_alarm=pc.p_false_alarm)
    o.misses += 1


def predicted(o: MapObject, t: float) -> None:
    """An unseen dynamic object: its filter predicted forward ("it should also disappear")."""
    o.persistence = o.filter.predict(t)
