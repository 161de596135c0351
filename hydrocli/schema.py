"""Shared pieces of the config language (pydantic v2, every model forbids unknown keys).

Controllers declare their own config section with these building blocks, so a
new controller brings its own validated keys (see hydrocli.controllers).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator


class Strict(BaseModel):
    """Base of every config section: unknown keys are errors, values are frozen."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class VelocityConfig(Strict):
    """``controller.velocity``: how the controller gets the piston velocity x2."""

    estimator: Literal["lpd", "true"] = Field(
        "lpd", description="lpd: low-pass differentiator of the position (C code); "
        "true: the plant's velocity (sim only)")
    cutoff: float = Field(70.0, gt=0, description="LPD corner a in a*s/(s+a) [rad/s]")
    median: bool = Field(True, description="3-tap median of (s_k, s_k-4, s_k-8) after the LPD")

    @field_validator("estimator", mode="before")
    @classmethod
    def _yaml_true(cls, v):
        # YAML reads a bare `true` as a boolean; the spelling is `estimator: true`
        return "true" if v is True else v


class PressureFilterConfig(Strict):
    """``controller.pressure_filter``: optional 3rd-order Butterworth on the load pressure."""

    enabled: bool = False
    cutoff: float = Field(10.0, gt=0, description="corner frequency [Hz]")
