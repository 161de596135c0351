"""The configs a commissioning writes: the tracking experiment on the rig with the identified
model and chosen settings (``commissioned``), and its twin in simulation on the identified
plant (``model_twin``), which the coarse sweep and the linearised map run.

The identified parameter file (``Identification.parameter_file()``) holds the plant's
mechanics (m, k, F_offset, the kinetic friction and what the data gave of f_str, v_str, f_v)
under ``plant.params`` and the controller's model (alpha, beta, gamma, m, k) under
``controller.model``.  The plant of eq. 2.3 is parameterised by the capacitance Ch, the leakage
Ctp and the valve coefficient Cv instead: Ch = A/alpha, Ctp = beta*Ch, Cv = gamma*Ch (MODEL.md
§2.4), so the identified plant in simulation has the identified alpha, beta and gamma.
Parameters the data did not determine keep the rig config's values.
"""

from __future__ import annotations

from hydrocli.config import ExperimentConfig, load_config, validate_dict
from hydrocli.model.controllers.backstepping import controller_model

#: the tracking experiment a commissioning proves, when the rig config is not one itself
TRACKING_PRESET = "rig_ch6_force_tracking_1hz"
#: the proof run's length [s] (its metrics window starts at the preset's settle_time, 5 s)
PROOF_DURATION = 10.0
#: the keys of the tracking experiment that come from the tracking preset
TRACKING_KEYS = ("reference", "controller", "metrics")


def is_force_tracking(cfg: ExperimentConfig) -> bool:
    """True for adaptive backstepping force tracking (the experiment a commissioning proves)."""
    return cfg.reference.quantity == "force" and cfg.controller.type == "adaptive_backstepping"


def tracking_doc(cfg: ExperimentConfig) -> dict:
    """The rig config as the tracking experiment: its own when it tracks force with adaptive
    backstepping, else its backend, plant, sensors and rate with the reference, controller and
    metrics of ``TRACKING_PRESET``; ``PROOF_DURATION`` long."""
    doc = cfg.resolved()
    if not is_force_tracking(cfg):
        task = load_config(TRACKING_PRESET).resolved()
        for key in TRACKING_KEYS:
            doc[key] = task[key]
        doc["plant"]["initial"] = task["plant"]["initial"]
    doc["duration"] = PROOF_DURATION
    return doc


def identified_plant(params_file: dict, cfg: ExperimentConfig) -> dict:
    """``plant.params`` of the identified plant: the mechanics of the parameter file, and Ch,
    Ctp, Cv from its alpha, beta, gamma (module doc), over nothing (the set's values stay for
    the rest)."""
    P = cfg.plant.parameters()
    out = dict(params_file.get("plant", {}).get("params", {}))
    model = params_file.get("controller", {}).get("model", {})
    if "alpha" in model:
        Ch = P.A / float(model["alpha"])
        out["Ch"] = Ch
        if "beta" in model:
            out["Ctp"] = float(model["beta"]) * Ch
        if "gamma" in model:
            out["Cv"] = float(model["gamma"]) * Ch
    return {k: float(v) for k, v in out.items()}


def identified_controller_model(params_file: dict, cfg: ExperimentConfig) -> dict:
    """``controller.model`` in full: the tracking experiment's controller model (``tracking_doc``:
    the rig config's own, or ``TRACKING_PRESET``'s for a config that tracks something else; its
    values for ``exact``: the config's plant), with the identified alpha, beta, gamma, m and k,
    and x_s the plant's."""
    controller = cfg.controller if is_force_tracking(cfg) else load_config(TRACKING_PRESET).controller
    base = controller_model(controller, cfg.plant.parameters()).model_dump()
    base.update({k: float(v) for k, v in params_file.get("controller", {}).get("model", {}).items()})
    plant = params_file.get("plant", {}).get("params", {})
    for k in ("m", "k"):  # the mechanics' own fit, when the controller section lacks it
        if k in plant and k not in params_file.get("controller", {}).get("model", {}):
            base[k] = float(plant[k])
    base["x_s"] = cfg.plant.parameters().x_s
    return base


def apply_settings(doc: dict, settings: dict) -> dict:
    """``doc`` with the chosen settings set ({dotted key: value}, e.g. controller.gains.k3)."""
    for path, value in settings.items():
        node = doc
        keys = path.split(".")
        for key in keys[:-1]:
            node = node.setdefault(key, {})
        node[keys[-1]] = value
    return doc


def commissioned(cfg: ExperimentConfig, params_file: dict, settings: dict, name: str,
                 identified: bool | None = None) -> dict:
    """The commissioned config (plain data, validated): the tracking experiment on the rig
    (``tracking_doc``) with the identified plant as its plant (the controller's view of the
    rig), the identified controller model and the chosen settings.  On a sim backend (a dry
    run) the plant section stays the config's own: it is the simulated rig, which the proof
    then runs on, as a rig's proof runs on the rig.  ``identified`` True: the identified plant
    whatever the backend (the map's ``model_twin``)."""
    doc = tracking_doc(cfg)
    doc["name"] = name
    doc["description"] = f"{cfg.name} commissioned: identified model, chosen gains and estimator"
    if identified or (identified is None and cfg.backend.type != "sim"):
        doc["plant"]["params"] = {**doc["plant"].get("params", {}), **identified_plant(params_file, cfg)}
    doc["controller"]["model"] = identified_controller_model(params_file, cfg)
    apply_settings(doc, settings)
    validate_dict(doc, f"<{name}>", check_files=False)
    return doc


def model_twin(doc: dict) -> dict:
    """The commissioned config in simulation (backend sim) on its own plant section, the
    identified plant, with the rig config's sensor model (``sensors``)."""
    twin = {**doc, "backend": "sim", "name": f"{doc['name']}_model"}
    twin["description"] = "the commissioned experiment simulated on the identified plant"
    return twin


def validated(doc: dict, source: str) -> ExperimentConfig:
    return validate_dict(doc, source, check_files=False)


__all__ = ["TRACKING_PRESET", "PROOF_DURATION", "is_force_tracking", "tracking_doc", "identified_plant",
           "identified_controller_model", "apply_settings", "commissioned", "model_twin", "validated"]
