"""hydroservo: a fixed-rate experiment runner for electro-hydraulic servo control.

The model, parameters and discretisation follow ``shared/spec/MODEL.md`` (after
R. Liu, *Nonlinear Control of Electro-Hydraulic Servosystems*, UIUC 1998).
"""

__version__ = "0.1.0"
