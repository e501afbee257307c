"""Magnetometer units of a trial log: the accepted spellings, the exact factors to nT, the check
that a calibration's trials can be fitted together.

A trial records the unit its ``mag_x/y/z`` numbers are in; the stored numbers are the logged
ones, never rescaled. :meth:`storage.repositories.trials.TrialRepository.load` — the one road from the store to the
numerics — multiplies physical units by their exact factor to nT; ``counts`` (a sensor's own
units, of unknown scale) go through unchanged. A fit can therefore combine trials in any
physical units, but never counts with a physical unit, nor the counts of two sensors:
:func:`check_trial_units` refuses that before any fit.

Spellings: ``counts`` (optionally ``counts:<sensor>``, naming the sensor when a vehicle has
several), ``nT``, ``uT`` (also ``µT``/``μT``), ``mG``, ``G``. Stores made before units were
checked hold free text: ``sensor units`` (the old default) and any other text that is not a
physical unit read as ``counts``.

May import: storage.errors, the standard library.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from storage.errors import InvalidUnitsError, NotFoundError, UnitsMismatchError

COUNTS = "counts"
#: Exact factors from each physical unit to nT [nT per unit].
NT_PER_UNIT = {"nT": 1.0, "uT": 1e3, "mG": 1e2, "G": 1e5}
#: The accepted units, in the order messages list them.
UNITS = (COUNTS, "nT", "uT", "mG", "G")
DEFAULT_UNITS = COUNTS
_ALIASES = {"µT": "uT", "μT": "uT"}  # micro sign (U+00B5) and Greek mu (U+03BC)
_SENSOR = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,31}")
#: What a store made before units were checked recorded by default.
LEGACY_SENSOR_UNITS = "sensor units"


@dataclass(frozen=True)
class Units:
    """A parsed unit: ``name`` (one of :data:`UNITS`) and, for counts, the sensor (or None)."""

    name: str
    sensor: str | None = None

    @property
    def physical(self) -> bool:
        return self.name != COUNTS

    @property
    def nT_per_unit(self) -> float | None:
        """Exact factor to nT [nT per unit]; None for counts (their scale is what a fit finds)."""
        return NT_PER_UNIT.get(self.name)

    @property
    def fitted_units(self) -> str:
        """The units a fit on this trial works in: nT for a physical unit, else the counts."""
        return "nT" if self.physical else str(self)

    def __str__(self) -> str:
        return self.name if self.sensor is None else f"{self.name}:{self.sensor}"


def parse_units(text) -> Units:
    """The :class:`Units` of a ``--units`` value; anything not listed raises :class:`InvalidUnitsError`.

    text : ``counts``, ``counts:<sensor>``, ``nT``, ``uT`` (``µT``), ``mG`` or ``G``; None means
    :data:`DEFAULT_UNITS` (counts).
    """
    if text is None:
        return Units(DEFAULT_UNITS)
    if not isinstance(text, str):
        raise InvalidUnitsError(f"units must be text, one of {', '.join(UNITS)}; got {text!r}")
    value = _ALIASES.get(text.strip(), text.strip())
    if value in NT_PER_UNIT:
        return Units(value)
    if value == COUNTS:
        return Units(COUNTS)
    name, colon, sensor = value.partition(":")
    if name == COUNTS and colon and _SENSOR.fullmatch(sensor):
        return Units(COUNTS, sensor)
    hint = ""
    close = [u for u in UNITS if u.lower() == name.lower()] or (["counts"] if name.lower() == "sensor units" else [])
    if name == COUNTS and colon:
        hint = " (a sensor name after 'counts:' is 1-32 letters, digits, '.', '_' or '-')"
    elif close:
        hint = f" (did you mean {close[0]!r}?)"
    raise InvalidUnitsError(f"units {text!r} are not one of {', '.join(UNITS)} (µT is accepted for uT, "
                            f"counts:<sensor> names a sensor){hint}")


def stored_units(text: str | None) -> Units:
    """The :class:`Units` of what a store recorded, including stores made before units were
    checked: ``sensor units`` and any other text that is not a unit read as counts."""
    try:
        return parse_units(text)
    except InvalidUnitsError:
        return Units(COUNTS)


def trial_units_family(units: Units) -> str:
    """What must agree across a calibration's trials: ``nT`` for every physical unit (they
    are converted), else the counts of one sensor."""
    return units.fitted_units


def check_trial_units(trials) -> str:
    """Refuse a set of trials a calibration cannot fit together; return the units of the fit.

    trials : mapping of role (``calibration``, ``out_and_back``, ``validation``…) to a trial
        record with ``trial_id`` and ``units`` (``storage.TrialRecord``), or an iterable of such
        records.

    Physical units mix freely (each is converted to nT). Counts mix only with the counts of the
    same sensor. Returns ``"nT"`` or the counts' units (``counts`` / ``counts:<sensor>``), which
    the coefficient document records as its ``raw_units``. Raises :class:`UnitsMismatchError`
    (code ``units_mismatch``) naming both units and their trials.
    """
    items = list(trials.items()) if isinstance(trials, dict) else [(getattr(t, "kind", "trial"), t) for t in trials]
    if not items:
        raise NotFoundError("no trial to check the units of: a calibration needs at least one trial")
    first_role, first = items[0]
    first_units = stored_units(first.units)
    for role, record in items[1:]:
        units = stored_units(record.units)
        if trial_units_family(units) != trial_units_family(first_units):
            raise UnitsMismatchError(
                f"the {first_role} trial {first.trial_id} is in {first_units} but the {role} trial "
                f"{record.trial_id} is in {units}: a calibration cannot fit counts together with a "
                "physical unit, nor the counts of two sensors; name trials in matching units "
                "(--calibration-trial, --out-and-back-trial, --validation-trial)", units=(str(first_units), str(units)),
                trial_ids=(first.trial_id, record.trial_id))
    return trial_units_family(first_units)


__all__ = ["COUNTS", "UNITS", "NT_PER_UNIT", "DEFAULT_UNITS", "Units", "parse_units", "stored_units",
           "check_trial_units", "trial_units_family", "LEGACY_SENSOR_UNITS"]
