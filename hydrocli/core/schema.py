"""Shared pieces of the config language (pydantic v2, every model forbids unknown keys).

Controllers declare their own config section with these building blocks, so a
new controller brings its own validated keys (see hydrocli.model.controllers).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator


class Strict(BaseModel):
    """Base of every config section: unknown keys are errors, values are frozen, numbers
    are finite and a YAML boolean is never read as a number."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _no_bool_numbers(cls, data):
        if isinstance(data, dict):
            for name, v in data.items():
                if not isinstance(v, bool):  # (the fields are looked up for booleans only: a sweep validates
                    continue                 # thousands of configs of a few dozen values each)
                field = cls.model_fields.get(name)
                if field is not None and field.annotation in (float, int):
                    want = "a number" if field.annotation is float else "an integer"
                    raise BoolNumberError(name, f"expected {want}, got {v!r}")
        return data


class FieldError(ValueError):
    """A section's check that fails on one of its fields (``field``), judged against others
    (``also``, fields of the same section): the config layer makes their key paths from the
    section's location, and names the override that set one of them (hydrocli.config)."""

    def __init__(self, field: str, msg: str, also: tuple = ()):
        super().__init__(msg)
        self.field = field
        self.msg = msg
        self.also = tuple(also)


class BoolNumberError(FieldError):
    """A YAML boolean where a number belongs; carries the field name for the key path."""


class ObserverTuning(Strict):
    """``controller.velocity.observer``: noise model of the steady-state Kalman observer
    (hydrocli.model.estimators.kalman_design)."""

    position_noise: float = Field(2.0e-5, gt=0, description="position measurement noise std [m] "
                                  "(12-bit LVDT: 37 um/sqrt(12) = 10.7 um of quantisation, plus noise)")
    force_walk: float = Field(1.0e3, gt=0, description="intensity of the unmodelled force's random walk "
                              "(friction, offset) [N/s^0.5]: larger is faster and noisier")
    force_input: Literal["measured", "filtered"] = Field("measured", description="the observer's force input: "
                                                         "the measured PL or the controller's filtered x3_hat")
    output_cutoff: float | None = Field(None, ge=0, description="Butterworth low-pass on the observer's "
                                        "velocity [rad/s]; null: the LPD's corner (velocity.cutoff), so the "
                                        "loop keeps the LPD's roll-off below the plant's modes; 0: none")
    output_order: int = Field(1, ge=1, le=3, description="order of that Butterworth low-pass")
    acceleration_cutoff: float = Field(20.0, ge=0, description="a_hat (in F_est = k*x1 + m*a_hat and the "
                                       "feed-forward's derivative) is the LPD of the observer's velocity through a "
                                       "1st-order Butterworth at this corner [rad/s]; 0: the LPD of x2_hat")


class VelocityConfig(Strict):
    """``controller.velocity``: how the controller gets the piston velocity x2."""

    estimator: Literal["lpd", "observer", "true"] = Field(
        "lpd", description="lpd: low-pass differentiator of the position (C code); "
        "observer: steady-state Kalman filter on the position with the measured pressure as force input; "
        "true: the plant's velocity (sim only)")
    cutoff: float = Field(70.0, gt=0, description="LPD corner a in a*s/(s+a) [rad/s] (also a_hat's)")
    median: bool = Field(True, description="3-tap median of (s_k, s_k-4, s_k-8) after the LPD (lpd only)")
    observer: ObserverTuning = Field(default_factory=ObserverTuning)

    @model_validator(mode="before")
    @classmethod
    def _median_only_for_lpd(cls, v):
        # the median filters the LPD's output: off for the other estimators, an error if asked for
        if isinstance(v, dict):
            est = "true" if v.get("estimator") is True else v.get("estimator", "lpd")
            if est in ("observer", "true"):  # (another value: the estimator's own error says what is allowed)
                if v.get("median", False) is True:
                    raise FieldError("median", f"applies to the lpd estimator only (estimator is {est!r}); "
                                     "remove it or set median: false", also=("estimator",))
                v = {**v, "median": v.get("median", False)}
        return v

    @field_validator("estimator", mode="before")
    @classmethod
    def _yaml_true(cls, v):
        # YAML reads a bare `true` as a boolean; the spelling is `estimator: true`
        return "true" if v is True else v


class PressureFilterConfig(Strict):
    """``controller.pressure_filter``: optional 3rd-order Butterworth on the load pressure."""

    enabled: bool = False
    cutoff: float = Field(10.0, gt=0, description="corner frequency [Hz]")


def nonzero_gain(v: float) -> float:
    """A calibration gain [SI/V] (``sensors.*.gain``, ``backend.channels.*.gain``): never zero."""
    if v == 0:
        raise ValueError("must be non-zero [SI/V]")
    return v


def fill_defaults(v, defaults: dict[str, dict]):
    """A section's raw mapping with each named sub-mapping completed from ``defaults[name]``:
    giving one key of a channel (``sensors.load_pressure.noise=0.01``,
    ``backend.channels.position.offset=0.05``) keeps the channel's other defaults
    (its calibration) instead of requiring them all."""
    if not isinstance(v, dict):
        return v
    v = dict(v)
    for name, d in defaults.items():
        if isinstance(v.get(name), dict):
            v[name] = {**d, **v[name]}
    return v
