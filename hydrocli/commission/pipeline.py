"""A commissioning, stage by stage: excite, identify, map, choose, prove, record.

``commission(config, overrides, root)`` runs the six stages on the rig the config names
(any backend: a ``daq`` rig, or ``sim`` for a dry run) and returns the ``commission.json``
document.  Every run file it makes (the excitation, the proof, the map's sweep points that
keep one) is an ordinary run in the runs folder ``root`` (listed by ``hydroservo list``),
tagged ``commission=<name>`` and ``commission_stage=<stage>``; its files are in one folder,
``<root>/commissions/<name>/``:

    params.yaml          the identified parameter file (Identification.parameter_file)
    model.yaml           the commissioned experiment in simulation on the identified plant
    commissioned.yaml    the rig config with the identified model and the chosen settings:
                         ``hydroservo run commissioned.yaml`` repeats the proof
    map.json             the linearised map and the coarse sweep, cell by cell (the sweep, under
                         ``<root>/sweeps/<name>_map``, keeps each point's row and a preview of its
                         signals, and a point that is not stable its run file;
                         ``hydroservo sweep regenerate <name>_map POINT`` makes any point's run)
    report.md, *.png     the report and its figures (hydrocli.commission.report)
    commission.json      identified, chosen, margin, proof (``--json`` prints the same)

A stage that cannot go on raises ``CommissionError`` with one line; the runs made so far stay
(and the folder says where the commissioning stopped, in ``commission.json``).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import yaml

from hydrocli import storage
from hydrocli.analysis import excitation
from hydrocli.analysis.identify import Identification, IdentifyError, identify
from hydrocli.analysis.runs import RunError, load_run
from hydrocli.commission import configs, report
from hydrocli.commission.timing import on_tick_times
from hydrocli.commission.search import (CommissionError, Grid, K3, K4, choices, coarse_sweep, identified_mass,
                                        linear_map, merge, option_of, settings_of, uses_mass)
from hydrocli.config import ConfigError, ExperimentConfig, load_config, validate_dict
from hydrocli.run import finish, provenance, runner
from hydrocli.sweep import spec as sweep_spec

#: the folder of a runs folder that holds the commissionings (not runs: hydrocli.storage.names.NOT_RUNS)
FOLDER = "commissions"
#: what the controller's model needs from the identification (m only for the options that use it)
REQUIRED = ("alpha", "gamma", "k")
STAGES = ("excite", "identify", "map", "choose", "prove", "record")
#: at most this many proof runs: the chosen cell, then the next that keeps the margin after each proof
#: that is not stable
PROOF_TRIES = 3


@dataclass
class Options:
    grid: Grid = field(default_factory=Grid)
    name: str | None = None
    workers: int | None = None


def _dump(path: Path, doc: dict, header: str = "") -> None:
    storage.atomic_write(path, (header + yaml.safe_dump(doc, sort_keys=False)).encode())


def clean(obj):
    """``obj`` as plain JSON data: a NaN or infinite number is None (null), as ``--json`` prints it."""
    if isinstance(obj, dict):
        return {str(k): clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [clean(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _json(path: Path, doc: dict) -> None:
    storage.atomic_write(path, (json.dumps(clean(doc), indent=1) + "\n").encode())


def _metrics(out) -> dict:
    return {k: {"value": float(v), "units": u} for k, (v, u) in out.metrics.items()}


def _stopped_before_map(folder: Path) -> str | None:
    """The stage at which the commissioning in ``folder`` stopped, if it stopped (a stage could not
    go on: a rig that did not answer, an identification that failed) before it made its map
    sweep, and its folder holds files only; else None (the name is taken)."""
    try:
        doc = json.loads((folder / "commission.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or "error" not in doc or "map" in doc or doc.get("stage") in ("map", "choose",
                                                                                           "prove", "done"):
        return None
    if any(not f.is_file() for f in folder.iterdir()):
        return None
    return str(doc.get("stage", "?"))


#: the commissioning's map is the sweep ``<name>_map``
MAP_SUFFIX = "_map"


class Commissioning:
    """One commissioning's state: its folder, its runs and the document it writes."""

    def __init__(self, cfg: ExperimentConfig, config_path: Path, overrides: list[str], root: Path,
                 options: Options, say: Callable[[str], None]):
        self.cfg, self.config_path, self.overrides = cfg, config_path, list(overrides)
        self.root = Path(root)
        self.options = options
        self.say = say
        stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
        self.name = options.name or f"{cfg.name}-{stamp}"
        self.folder = self.root / FOLDER / self.name
        try:
            self.folder.mkdir(parents=True, exist_ok=False)
        except FileExistsError:
            stopped = _stopped_before_map(self.folder)
            if stopped is None:
                raise
            for f in self.folder.iterdir():  # (its files only: _stopped_before_map checked there is nothing else)
                f.unlink()
            say(f"commission {self.name}: its folder held a commissioning that stopped at {stopped} before "
                f"any map was made: started again in it (that one's runs are kept)")
        self.t0 = time.perf_counter()
        self.doc: dict = {"name": self.name, "config": str(config_path), "overrides": self.overrides,
                          "folder": str(self.folder), "backend": cfg.backend.type, "runs": [], "stage": "excite"}
        self.ident: Identification | None = None
        self.excitation_runs: list = []
        self._choices = None   # search.choices' iterator, once choose has run

    # -------------------------------------------------------------- runs

    def _run(self, cfg: ExperimentConfig, stage: str, source_path: Path | None = None):
        source = provenance.from_file(source_path or self.config_path, [] if source_path else self.overrides,
                                      command="commission")
        out = runner.execute(cfg, self.root, source=source, extra_attrs={"commission": self.name,
                                                                          "commission_stage": stage})
        finish.index(out)
        try:
            storage.update_meta(out.path.parent, {"commission": self.name, "commission_stage": stage})
        except storage.StoreError:
            pass
        self.doc["runs"].append({"run_id": out.run_id, "stage": stage, "status": out.status,
                                 "verdict": out.verdict})
        self._save()
        return out

    def _save(self) -> None:
        _json(self.folder / "commission.json", self.doc)

    def _line(self, stage: str, text: str, t_stage: float) -> None:
        i = STAGES.index(stage) + 1
        self.say(f"[{i}/6] {stage:<8} {text}  ({time.perf_counter() - t_stage:.0f} s)")

    def fail(self, stage: str, msg: str) -> CommissionError:
        self.doc["stage"] = stage
        self.doc["error"] = msg
        self.doc["wall_s"] = time.perf_counter() - self.t0
        self._save()
        kept = ", ".join(r["run_id"] for r in self.doc["runs"])
        return CommissionError(f"commission {self.name}: {stage}: {msg}" + (f" (runs kept: {kept}; "
                               f"folder {self.folder})" if kept else f" (folder {self.folder})"))

    # -------------------------------------------------------------- stages

    def excite(self) -> None:
        t = time.perf_counter()
        try:
            design = excitation.design(self.cfg)
        except (ValueError, ConfigError) as exc:
            raise self.fail("excite", f"no excitation fits the config's limits: {exc}") from None
        for rname, doc in design:
            try:
                c = doc if isinstance(doc, ExperimentConfig) else validate_dict(doc, f"<excitation {rname}>",
                                                                                 check_files=False)
            except ConfigError as exc:
                raise self.fail("excite", f"excitation {rname}: {exc}") from None
            out = self._run(c, f"excite_{rname}")
            if out.status != "complete":
                raise self.fail("excite", f"excitation run {rname} ({out.run_id}) {out.status}: {out.reason}")
            self.excitation_runs.append(out)
        self._line("excite", ", ".join(f"{r.run_id} ({s})" for r, (s, _) in zip(self.excitation_runs, design)), t)

    def late_ticks(self) -> int:
        """Ticks of the excitation runs that started late (``tick_overruns``; 0 in simulation)."""
        return int(sum((o.metrics.get("tick_overruns") or (0.0,))[0] or 0 for o in self.excitation_runs))

    def identify(self, again: bool = True) -> dict:
        """The identified parameter file.  When the excitation runs had late ticks (a rig on a
        loaded machine) and do not identify the plant, they are kept and the plant is excited
        once more (``again``), the new runs alone identified."""
        t = time.perf_counter()
        self.doc["stage"] = "identify"
        try:
            runs = [on_tick_times(load_run(o.path)) for o in self.excitation_runs]
        except RunError as exc:
            raise self.fail("identify", str(exc)) from None
        late = self.late_ticks()

        def retry(what: str):
            if not (again and late):
                return None
            self.say(f"      the excitation runs had {late} late tick(s) and {what}: exciting again")
            self.excitation_runs = []
            self.excite()
            return self.identify(again=False)

        late_note = f"; their {late} late tick(s) may be why (a loaded machine)" if late else ""
        try:
            ident = identify(runs)
            pfile = ident.parameter_file()
        except IdentifyError as exc:
            done = retry("cannot identify the plant")
            if done is not None:
                return done
            raise self.fail("identify", f"the excitation runs cannot identify the plant: {exc}{late_note}") from None
        self.ident = ident
        est = {e.name: e for e in ident.estimates}
        missing = [n for n in REQUIRED if n not in est or not est[n].reliable]
        self.doc["identified"] = ident.to_dict()
        self.doc["identification_notes"] = list(ident.notes)
        if missing:
            done = retry(f"do not determine {', '.join(missing)}")
            if done is not None:
                return done
            why = "; ".join(f"{n}: {est[n].why if n in est else 'not estimated'}" for n in missing)
            raise self.fail("identify", f"the excitation runs do not determine {', '.join(missing)} ({why})"
                            + late_note)
        if "m" not in est or not est["m"].reliable:
            keep = tuple(o for o in self.options.grid.estimators if not uses_mass(o))
            why = est["m"].why if "m" in est else "not estimated"
            if not keep:
                raise self.fail("identify", f"the excitation runs do not determine m ({why}), and every option "
                                "of the grid uses it (add --options load)")
            self.options.grid = replace(self.options.grid, estimators=keep)
            self.doc["identification_notes"].append(
                f"m not determined ({why}): the options whose force estimate or observer use m are left out "
                f"(mapped: {', '.join(keep)}); the model twin keeps the config's m")
        _dump(self.folder / "params.yaml", pfile,
              f"# identified by hydroservo commission {self.name} from runs "
              f"{', '.join(o.run_id for o in self.excitation_runs)}\n")
        shown = [n for n in ("m", *REQUIRED) if n in est and est[n].reliable]
        self._line("identify", "  ".join(f"{n} {est[n].value:.4g} ±{100 * est[n].ci / abs(est[n].value):.1f} %"
                                         for n in shown)
                   + ("" if "m" in shown else "  (m not determined: options without m only)"), t)
        return pfile

    def map(self, pfile: dict) -> tuple[ExperimentConfig, list]:
        t = time.perf_counter()
        self.doc["stage"] = "map"
        g = self.options.grid
        m_id = float(configs.identified_controller_model(pfile, self.cfg)["m"])
        start = settings_of(g.cells()[0], m_id)
        try:
            twin_doc = configs.model_twin(configs.commissioned(self.cfg, pfile, start, f"{self.name}",
                                                               identified=True))
            _dump(self.folder / "model.yaml", twin_doc, "# the commissioned experiment simulated on the "
                  "identified plant (the coarse sweep's config)\n")
            twin = configs.validated(twin_doc, str(self.folder / "model.yaml"))
        except ConfigError as exc:
            raise self.fail("map", f"the identified model does not make a config: {exc}") from None
        cells = linear_map(twin, g)
        rows, sweep_dir = coarse_sweep(self.folder / "model.yaml", g, self.root, f"{self.name}{MAP_SUFFIX}",
                                       identified_mass(twin), self.options.workers)
        cells = merge(cells, rows)
        for c in cells:  # the sweep's run files (its points that are not stable) are the commissioning's too
            if c.run_id:
                try:
                    storage.update_meta(storage.find_dir(self.root, c.run_id),
                                        {"commission": self.name, "commission_stage": "map"})
                except storage.StoreError:
                    pass
        self.doc["map"] = {"sweep": f"{self.name}{MAP_SUFFIX}", "sweep_folder": str(sweep_dir),
                           "cells": [c.as_dict() for c in cells]}
        _json(self.folder / "map.json", self.doc["map"])
        n_lin = sum(c.predicted == "stable" for c in cells)
        n_sw = sum(c.verdict == "stable" for c in cells)
        self._line("map", f"{len(cells)} cells: {n_lin} stable linearised, {n_sw} stable in the coarse sweep "
                   f"(sweep {self.name}_map)", t)
        return twin, cells

    def choose(self, twin: ExperimentConfig, cells: list):
        """The best cell that keeps the margin; called again after a proof that was not stable,
        the next one (None when no further cell keeps it)."""
        t = time.perf_counter()
        self.doc["stage"] = "choose"
        if self._choices is None:
            self._choices = choices(twin, cells)
        try:
            ch = next(self._choices)
        except StopIteration:  # (choices raises only before its first cell)
            return None
        except CommissionError as exc:
            raise self.fail("choose", str(exc).removeprefix("choose: ")) from None
        s = ch.cell.settings
        self.doc["chosen"] = {"option": option_of(s), **s, "predicted": {k: ch.cell.metrics.get(k) for k in
                                                 ("rms_error_pct", "load_force_rms_error_pct")},
                              "sweep_point": ch.cell.point, "sweep_run_id": ch.cell.run_id}
        self.doc["margin"] = mg = ch.margin_doc(twin.T)
        self._line("choose", f"{option_of(s)}, k3 {s[K3]:g} 1/s, k4 {s[K4]:g} 1/s: predicted "
                   f"{ch.cell.metrics.get('rms_error_pct', float('nan')):.1f} % vs F_est, "
                   f"{ch.cell.metrics.get('load_force_rms_error_pct', float('nan')):.1f} % vs load force; "
                   f"margin held ({mg['checks_stable']} checks stable, worst rho {mg['worst_spectral_radius']:.5f}"
                   + (f", its mode's time constant {mg['slowest_time_constant_s']:.3g} s" if mg["slowest_time_constant_s"] else "")
                   + (f"; not checked: {'; '.join(mg['not_checked'])}" if mg["not_checked"] else "") + ")",
                   t)
        return ch

    def prove(self, pfile: dict, ch) -> tuple[object, Path]:
        t = time.perf_counter()
        self.doc["stage"] = "prove"
        doc = configs.commissioned(self.cfg, pfile, ch.cell.settings, f"{self.cfg.name}_commissioned")
        path = self.folder / "commissioned.yaml"
        _dump(path, doc, f"# commissioned by hydroservo commission {self.name}: the identified model "
              f"(params.yaml) and the chosen settings; run it with: hydroservo run {path}\n")
        cfg = configs.validated(doc, str(path))
        out = self._run(cfg, "proof", source_path=path)
        self.doc["proof"] = {"run_id": out.run_id, "status": out.status, "reason": out.reason,
                             "verdict": out.verdict, "verdict_reason": out.verdict_reason, "metrics": _metrics(out)}
        self.doc["commissioned"] = str(path)
        m = out.metrics
        lf = m.get("load_force_rms_error_pct")
        self._line("prove", f"{out.run_id} {out.status}, verdict {out.verdict}, "
                   f"{m.get('rms_error_pct', (float('nan'),))[0]:.1f} % vs F_est"
                   + (f", {lf[0]:.1f} % vs load force" if lf else ""), t)
        if out.status != "complete":
            raise self.fail("prove", f"the proof run {out.run_id} {out.status}: {out.reason}")
        return out, path

    def record(self, proof) -> dict:
        t = time.perf_counter()
        self.doc["stage"] = "done"
        self.doc["wall_s"] = time.perf_counter() - self.t0
        figures = report.write(self, proof)
        self.doc["report"] = str(self.folder / "report.md")
        self.doc["figures"] = [str(p) for p in figures]
        self.doc["wall_s"] = time.perf_counter() - self.t0
        self._save()
        self._line("record", f"{self.folder} (report.md, commissioned.yaml, commission.json; "
                   f"{self.doc['wall_s']:.0f} s in all)", t)
        return clean(self.doc)


def commission(config: Path, overrides: list[str], root: Path, options: Options | None = None,
               say: Callable[[str], None] = lambda s: None) -> dict:
    """Commission the rig of ``config`` (module doc); the commission.json document."""
    options = options or Options()
    # (the name is a folder of runs/commissions/ and, with _map, a sweep's id: checked before anything runs)
    longest = sweep_spec.NAME_MAX - len(MAP_SUFFIX)
    if options.name is not None and not sweep_spec.good_name(options.name, longest):
        raise CommissionError(f"--name: got {options.name!r} (a commissioning's name is a folder's name: "
                              f"{sweep_spec.name_rule(longest)})")
    cfg = load_config(config, overrides)
    c = Commissioning(cfg, Path(config), overrides, root, options, say)
    c.excite()
    pfile = c.identify()
    twin, cells = c.map(pfile)
    ch = c.choose(twin, cells)
    proof, _ = c.prove(pfile, ch)
    # the rig has the last word: a proof that is not stable (a loop the model and its margin
    # call stable, e.g. from the rig's own timing) is kept, and the next cell that keeps the
    # margin is proven, at most PROOF_TRIES in all
    for _ in range(PROOF_TRIES - 1):
        if proof.verdict == "stable":
            break
        c.doc.setdefault("proofs_not_stable", []).append(
            {**{k: c.doc["proof"][k] for k in ("run_id", "verdict", "verdict_reason")},
             "settings": dict(ch.cell.settings)})
        say(f"      the rig calls it {proof.verdict}: proving the next cell that keeps the margin")
        nxt = c.choose(twin, cells)
        if nxt is None:
            break
        ch = nxt
        proof, _ = c.prove(pfile, ch)
    return c.record(proof)


__all__ = ["commission", "Commissioning", "Options", "FOLDER", "STAGES", "CommissionError"]
