"""An FMU as a Loom model: :class:`FmuModel`.

A project file's ``fmu: path/to/model.fmu`` entry is hosted as this class (the
project loader makes it ``run: loom.adapters.fmu:FmuModel`` with the FMU's
absolute path as the option ``fmu``)::

    models:
      plant:
        fmu: plant.fmu
        options: {stop_time: 10 s, step_size: 0.01 s}

Its interface is read from ``modelDescription.xml`` with fmpy
(:mod:`.description`); an evaluation simulates the FMU from ``start_time`` to
``stop_time`` with the inputs as start values and answers the outputs' values
at the end -- or, with ``steady_state: {tolerance: 1e-9}``, at the first
communication point where no real output moved by more than ``tolerance``
(relative to max(1, |y|)) over one step.

The FMU is extracted and instantiated once; every evaluation resets the same
instance (FMI's ``reset``), which costs a fraction of a fresh instantiation
(benchmarks/README.md), and the evaluations of one host are serialized on it
(``replicas:`` gives parallelism).  A failed simulation raises
:class:`loom.AnalysisError` naming the FMI call, the time, and the last lines
of the FMU's own log.
"""

from __future__ import annotations

import collections
import math
import shutil
import threading
import weakref
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from loom import AnalysisError, Model
from loom._exceptions import DeclarationError
from loom.units import UnitError, conversion, parse_quantity

from .description import Variable, variables

#: Options an FMU model takes (besides ``fmu``, its path, which the project loader sets).
OPTIONS = ("fmu", "start_time", "stop_time", "step_size", "steady_state", "interface", "solver",
           "relative_tolerance")
INTERFACES = {"co-simulation": "CoSimulation", "model-exchange": "ModelExchange"}
SOLVERS = ("CVode", "Euler")
#: Lines of the FMU's log kept for the message of a failed simulation.
LOG_LINES = 20
_STATUS = {0: "ok", 1: "warning", 2: "discard", 3: "error", 4: "fatal", 5: "pending"}


def _fmpy():
    try:
        import fmpy
        import fmpy.simulation
    except ImportError as exc:  # the extra is missing
        raise DeclarationError("an FMU model needs fmpy: pip install 'loom-mdo[fmu]'") from exc
    return fmpy


class FmuModel(Model):
    """An FMU (FMI 2.0 or 3.0, co-simulation or model exchange) simulated to a stop time."""

    def setup(self) -> None:
        fmpy = _fmpy()
        opts = self.options
        unknown = sorted(set(opts) - set(OPTIONS))
        path = Path(str(opts.get("fmu", "")))
        self.path = path
        who = path.name or "FMU"
        self._who_fmu = who
        if unknown:
            raise DeclarationError(f"{who}: unknown option {', '.join(unknown)} (an FMU model takes "
                                   f"{', '.join(OPTIONS[1:])})")
        if not opts.get("fmu"):
            raise DeclarationError("an FMU model needs the option fmu: the path of its .fmu file")
        if not path.is_file():
            raise DeclarationError(f"{who}: no such file {path}")
        if not zipfile.is_zipfile(path):
            raise DeclarationError(f"{who}: {path} is not an FMU (not a zip archive)")
        try:
            md = fmpy.read_model_description(str(path), validate=True)
        except Exception as exc:  # noqa: BLE001 - fmpy raises plain Exceptions for bad descriptions
            raise DeclarationError(f"{who}: modelDescription.xml is not valid: {exc}") from exc
        self.md = md
        self.name = self.name or md.modelName or path.stem
        self.version = md.guid or "1"
        self.description = md.description or f"The FMU {path.name} (FMI {md.fmiVersion})."
        self._fmi2 = md.fmiVersion == "2.0"
        if not (self._fmi2 or md.fmiVersion.startswith("3.")):
            raise DeclarationError(f"{who}: FMI {md.fmiVersion} is not supported (FMI 2.0 and 3.0 are)")

        # -- the interface type, the experiment ------------------------------------------------------------------
        offered = [k for k, v in INTERFACES.items() if getattr(md, _attr(v)) is not None]
        if not offered:
            raise DeclarationError(f"{who}: the FMU offers neither co-simulation nor model exchange")
        interface = opts.get("interface", offered[0])
        if interface not in INTERFACES:
            raise DeclarationError(f"{who}: interface must be co-simulation or model-exchange, not {interface!r}")
        if interface not in offered:
            raise DeclarationError(f"{who}: the FMU does not offer {interface} (it offers {', '.join(offered)})")
        self.fmi_type = INTERFACES[interface]
        solver = opts.get("solver", "CVode")
        if solver not in SOLVERS:
            raise DeclarationError(f"{who}: solver must be CVode or Euler, not {solver!r}")
        self.solver = solver
        experiment = md.defaultExperiment
        self.start_time = self._seconds("start_time", _experiment(experiment, "startTime", 0.0), allow_zero=True)
        self.stop_time = self._seconds("stop_time", _experiment(experiment, "stopTime", None))
        if self.stop_time is None:
            raise DeclarationError(f"{who}: give options.stop_time (the FMU has no default experiment stop time)")
        if self.stop_time <= self.start_time:
            raise DeclarationError(f"{who}: stop_time {self.stop_time:g} s is not after start_time "
                                   f"{self.start_time:g} s")
        self.step_size = self._seconds("step_size", _experiment(experiment, "stepSize", None))
        if self.step_size is not None and self.step_size > self.stop_time - self.start_time:
            raise DeclarationError(f"{who}: step_size {self.step_size:g} s is longer than the simulated time")
        rtol = opts.get("relative_tolerance", _experiment(experiment, "tolerance", None))
        self.relative_tolerance = None if rtol is None else self._positive("relative_tolerance", rtol)
        self.steady_tolerance: float | None = None
        if "steady_state" in opts:
            steady = opts["steady_state"]
            if not isinstance(steady, Mapping) or set(steady) != {"tolerance"}:
                raise DeclarationError(f"{who}: steady_state is a mapping {{tolerance: 1e-9}}, not {steady!r}")
            self.steady_tolerance = self._positive("steady_state.tolerance", steady["tolerance"])

        # -- the variables ----------------------------------------------------------------------------------------
        self.variables: list[Variable] = variables(md, fmu=who)
        self._inputs = [v for v in self.variables if v.is_input]
        self._outputs = [v for v in self.variables if not v.is_input]
        if not self._outputs:
            raise DeclarationError(f"{who}: the FMU has no output a Loom model could answer")
        for v in self.variables:
            bounds = dict(minimum=v.minimum, maximum=v.maximum, choices=v.choices, unit=v.unit,
                          type=v.type, description=v.description or f"FMU {v.fmi_causality} {v.fmi_name}")
            if v.is_input:
                self.add_input(v.name, default=v.default, **bounds)
            else:
                self.add_output(v.name, **bounds)
        self._real_outputs = [v for v in self._outputs if v.fmi_type in ("Real", "Float64", "Float32")]

        # -- one instance, reused --------------------------------------------------------------------------------
        self._lock = threading.Lock()
        self._log: collections.deque[str] = collections.deque(maxlen=LOG_LINES)
        self._unzipdir = fmpy.extract(str(path))
        # removed when the model is collected or, at the latest, when the process exits
        weakref.finalize(self, shutil.rmtree, self._unzipdir, ignore_errors=True)
        self._instance = None

    # -- options ---------------------------------------------------------------------------------------------------
    def _positive(self, key: str, value: Any) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0 or \
                not math.isfinite(value):
            raise DeclarationError(f"{self._who_fmu}: {key} must be a number above 0, not {value!r}")
        return float(value)

    def _seconds(self, key: str, default: Any, *, allow_zero: bool = False) -> float | None:
        value = self.options.get(key, default)
        if value is None:
            return None
        seconds = value
        if isinstance(value, str):
            try:
                magnitude, unit = parse_quantity(value)
                seconds = conversion(unit, "s").apply(magnitude) if unit else magnitude
            except UnitError:
                raise DeclarationError(f"{self._who_fmu}: {key} {value!r} is not a time such as 10 s") from None
        if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not math.isfinite(seconds) or \
                (seconds < 0 if allow_zero else seconds <= 0):
            raise DeclarationError(f"{self._who_fmu}: {key} must be a time {'of 0 s or more' if allow_zero else 'above 0 s'}, "
                                   f"not {value!r}")
        return float(seconds)

    # -- the FMU ---------------------------------------------------------------------------------------------------
    def _logger(self):
        """The FMU's log callback: its lines, kept for messages (FMI 2.0 and 3.0 differ in arguments)."""
        def keep(status: int, category: Any, message: Any) -> None:
            text = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message)
            cat = category.decode("utf-8", "replace") if isinstance(category, bytes) else str(category or "")
            self._log.append(f"[{_STATUS.get(int(status), status)}] {cat}: {text.strip()}")

        if self._fmi2:
            return lambda env, name, status, category, message: keep(status, category, message)
        return lambda env, status, category, message: keep(status, category, message)

    def _instantiate(self):
        fmpy = _fmpy()
        # FMI 2.0's logger needs fmpy's proxy (it formats the variadic message); it is kept alive on self
        self._callback = self._logger()
        return fmpy.simulation.instantiate_fmu(self._unzipdir, self.md, self.fmi_type, debug_logging=True,
                                               logger=self._callback)

    def _free(self) -> None:
        if self._instance is not None:
            try:
                self._instance.freeInstance()
            except Exception:  # noqa: BLE001 - a broken instance is dropped all the same
                pass
            self._instance = None

    def close(self) -> None:
        """Free the instance and remove the extracted FMU."""
        with self._lock:
            self._free()
            shutil.rmtree(self._unzipdir, ignore_errors=True)

    def evaluate(self, inputs: Mapping[str, Any]) -> dict[str, Any]:
        start_values = {v.fmi_name: v.to_fmi(inputs[v.name]) for v in self._inputs}
        with self._lock:
            self._log.clear()
            if self._instance is None:
                try:
                    self._instance = self._instantiate()
                except Exception as exc:  # noqa: BLE001
                    raise AnalysisError(self.name, self._failure("instantiating it failed", exc)) from exc
            fmu = self._instance
            last: dict[str, float] = {}
            reached: list[float] = []
            steady: list[float] = []

            def step_finished(time: float, recorder: Any) -> bool:
                reached.append(time)
                if self.steady_tolerance is None:
                    return True
                now = self._read(fmu, self._real_outputs)
                if last and all(abs(now[n] - last[n]) <= self.steady_tolerance * max(1.0, abs(now[n])) for n in now):
                    steady.append(time)
                    return False
                last.update(now)
                return True

            try:
                _fmpy().simulate_fmu(
                    self._unzipdir, model_description=self.md, fmu_instance=fmu, fmi_type=self.fmi_type,
                    start_time=self.start_time, stop_time=self.stop_time, step_size=self.step_size,
                    output_interval=self.step_size, relative_tolerance=self.relative_tolerance,
                    solver=self.solver, start_values=start_values, output=[], step_finished=step_finished,
                    record_events=False)
                values = self._read(fmu, self._outputs)
            except Exception as exc:  # noqa: BLE001 - fmpy raises FMICallException and plain Exceptions
                at = f" at t={reached[-1]:g} s" if reached else f" at t={self.start_time:g} s"
                message = self._failure(f"the simulation failed{at}", exc)
                self._recycle()
                raise AnalysisError(self.name, message) from exc
            end = reached[-1] if reached else self.start_time
            if not steady and end < self.stop_time - 1e-9 * max(1.0, abs(self.stop_time)):
                # a step the FMU discarded, or its request to terminate: fmpy stops there without raising
                message = self._failure(f"the simulation stopped at t={end:g} s, before stop_time {self.stop_time:g} s "
                                        "(the FMU discarded a step or asked to terminate)", None)
                self._recycle()
                raise AnalysisError(self.name, message)
            self._recycle()
        if self.steady_tolerance is not None and not steady:
            raise AnalysisError(self.name, f"FMU {self._who_fmu}: no steady state by stop_time {self.stop_time:g} s "
                                           f"(steady_state.tolerance {self.steady_tolerance:g}); raise stop_time")
        return {v.name: v.from_fmi(values[v.name]) for v in self._outputs}

    def _recycle(self) -> None:
        """Back to the instantiated state for the next evaluation (a fresh instance if reset fails)."""
        try:
            self._instance.reset()
        except Exception:  # noqa: BLE001
            self._free()

    def _failure(self, what: str, exc: Exception | None) -> str:
        lines = list(self._log)
        log = ("; the FMU's log: " + " | ".join(lines)) if lines else "; the FMU logged nothing"
        return f"FMU {self._who_fmu}: {what}{f': {exc}' if exc is not None else ''}{log}"

    def _read(self, fmu: Any, wanted: list[Variable]) -> dict[str, Any]:
        """The current values of ``wanted``, by Loom name, through the instance's typed getters."""
        groups: dict[str, list[Variable]] = {}
        for v in wanted:
            groups.setdefault(v.fmi_type, []).append(v)
        values: dict[str, Any] = {}
        for fmi_type, group in groups.items():
            getter = getattr(fmu, f"get{_getter(fmi_type, self._fmi2)}")
            for v, value in zip(group, getter([v.value_reference for v in group])):
                values[v.name] = value
        return values


def _attr(fmi_type: str) -> str:
    return "coSimulation" if fmi_type == "CoSimulation" else "modelExchange"


def _experiment(experiment: Any, attr: str, default: Any) -> Any:
    value = getattr(experiment, attr, None) if experiment is not None else None
    return default if value in (None, "") else float(value)


def _getter(fmi_type: str, fmi2: bool) -> str:
    if fmi2:
        return {"Enumeration": "Integer"}.get(fmi_type, fmi_type)
    return {"Enumeration": "Int64"}.get(fmi_type, fmi_type)
