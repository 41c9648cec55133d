"""What the filter reads of a step: its contacts and free points, checked, and what its
sensor's typed observation adds (:mod:`tslam.sensors`): a whisker sweep's shaft points, swept
arcs and deflection contact points, and each contact's direction for the one-sided blob."""

from __future__ import annotations

import numpy as np

from tslam.backends.base import Step
from tslam.errors import TslamError
from tslam.sensors import whisker
from tslam.sensors.laser import LaserScan


def observations(step: Step) -> tuple[np.ndarray, np.ndarray]:
    """The step's contacts ``(K, 2)`` and free points ``(M, 2)``, head frame, checked."""
    contacts = np.asarray(step.contacts, dtype=float).reshape(-1, 2)
    free = np.asarray(step.free, dtype=float).reshape(-1, 2)
    if not (np.all(np.isfinite(contacts)) and np.all(np.isfinite(free))):
        raise TslamError(f"step {step.index}: contacts and free points must be finite")
    return contacts, free


def whisker_sweep(step: Step) -> whisker.WhiskerSweep | None:
    """The step's whisker sweep, or None for another sensor's step."""
    obs = step.observation
    return obs if isinstance(obs, whisker.WhiskerSweep) else None


def contacts_from_deflection(step: Step, contacts: np.ndarray, overshoot_rad: float) -> np.ndarray:
    """Contacts moved from the whisker tip to the radial distance their bending implies
    (:func:`tslam.sensors.whisker.contacts_from_deflection`). Needs ``step.deflection`` and the
    step's whisker sweep; otherwise the contacts are returned unchanged."""
    sweep = whisker_sweep(step)
    if step.deflection is None or sweep is None or not len(contacts):
        return contacts
    return whisker.contacts_from_deflection(sweep, contacts, step.deflection, overshoot_rad)


def free_group_size(step: Step) -> int:
    """Free points per swept arc: ``S`` of a whisker sweep's tips ``(W, S, 2)``, else 1 (each
    free point on its own)."""
    sweep = whisker_sweep(step)
    if sweep is None:
        return 1
    return int(np.shape(sweep.tips)[-2])


def contact_directions(step: Step, n_contacts: int, side: str = "beyond") -> np.ndarray:
    """Unit vectors ``(K, 2)``, head frame, pointing from each contact's free side into the
    surface, for the one-sided blob.

    ``side="beyond"``: from the sensor's origin to the contact (the touching whisker's base for
    a whisker sweep, the laser's mount for a laser scan, else the head's origin).
    ``side="ahead"``: the direction the tip was moving when it stopped, from the last free
    sample of its sweep to the contact (:func:`tslam.sensors.whisker.contact_origins`); the
    cells behind were swept free. Falls back to ``"beyond"`` where a step has no sweep. A zero
    vector keeps the whole blob."""
    contacts = np.asarray(step.contacts, dtype=float).reshape(-1, 2)
    origin = np.zeros((n_contacts, 2))
    sweep = whisker_sweep(step)
    if sweep is not None:
        origin = whisker.contact_origins(sweep, n_contacts, side)
    elif isinstance(step.observation, LaserScan):
        origin = np.broadcast_to(np.asarray(step.observation.mount, float)[:2], (n_contacts, 2))
    d = contacts - origin
    norm = np.hypot(d[:, 0], d[:, 1])
    out = np.zeros_like(d)
    ok = norm > 0
    out[ok] = d[ok] / norm[ok, None]
    return out


def shaft_points(
    step: Step, fractions, pressed_deg: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The clearance model's points of the step's :class:`~tslam.sensors.whisker.WhiskerSweep`
    (:func:`tslam.sensors.whisker.shaft_points`: shaft points ``(W, S, F, 2)``, swept ``(W, S)``,
    pressed ``(W,)``); a step without a sweep is an error."""
    sweep = whisker_sweep(step)
    if sweep is None:
        raise TslamError(
            f"step {step.index}: localisation_model=clearance needs the whiskers' sweeps "
            "(a WhiskerSweep observation: whisker logs)"
        )
    return whisker.shaft_points(sweep, fractions, pressed_deg)
