"""FMUs the tests build themselves: nothing is downloaded.

:func:`build_lag` builds an FMI 2.0 co-simulation FMU with pythonfmu from the
Python class in :data:`LAG_SOURCE` -- a first-order lag ``tau y' = gain u - y``
stepped exactly (``y += (gain u - y)(1 - exp(-h/tau))``), so its value at the stop
time is the closed form :func:`lag_closed_form` to rounding.  pythonfmu writes no
units, bounds or discrete variabilities, so the builder then writes them into
the FMU's modelDescription.xml, as a tool exporting a real model would have
(``units``: the unit definitions to write, so that a test can also give one
that pint has no equivalent for).
"""

from __future__ import annotations

import math
import shutil
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

LAG_SOURCE = '''
import math
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Boolean, Integer, Real, String
from pythonfmu.enums import Fmi2Status


class Lag(Fmi2Slave):
    description = "A first-order lag: tau dy/dt = gain u - y, y(0) = y0"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.tau = 2.0
        self.gain = 1.5
        self.y0 = 0.0
        self.frozen = False
        self.tag = "lag"
        self.u = 0.0
        self.y = 0.0
        self.rate = 0.0
        self.steps = 0
        self.label = ""
        P, T = Fmi2Causality.parameter, Fmi2Variability.tunable
        self.register_variable(Real("tau", causality=P, variability=T))
        self.register_variable(Real("gain", causality=P, variability=T))
        self.register_variable(Real("y0", causality=P, variability=T))
        self.register_variable(Boolean("frozen", causality=P, variability=T))
        self.register_variable(String("tag", causality=P, variability=T))
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))
        self.register_variable(Real("rate", causality=Fmi2Causality.output))
        self.register_variable(Integer("steps", causality=Fmi2Causality.output))
        self.register_variable(String("label", causality=Fmi2Causality.output))

    def exit_initialization_mode(self):
        self.y = self.y0
        self.steps = 0
        self.label = self.tag.upper()
        self.rate = (self.gain * self.u - self.y) / self.tau

    def do_step(self, current_time, step_size):
        if abs(self.u) > 1000.0:
            self.log(f"u = {self.u:g} m is beyond the actuator's range of 1000 m", status=Fmi2Status.error)
            return False
        if not self.frozen:
            target = self.gain * self.u
            self.y = target + (self.y - target) * math.exp(-step_size / self.tau)
        self.rate = 0.0 if self.frozen else (self.gain * self.u - self.y) / self.tau
        self.steps += 1
        return True
'''

#: Units as the lag's description declares them: variable -> (unit, min, max).
LAG_UNITS = {"tau": ("s", "0.001", "1000"), "gain": ("1", None, None), "y0": ("m", None, None),
             "u": ("m", "-2000", "2000"), "y": ("m", None, None), "rate": ("m/s", None, None)}
#: FMI unit definitions: name -> BaseUnit attributes.
LAG_UNIT_DEFINITIONS = {"m": {"m": "1"}, "s": {"s": "1"}, "m/s": {"m": "1", "s": "-1"}, "1": {}}


def lag_closed_form(u: float, *, tau: float = 2.0, gain: float = 1.5, y0: float = 0.0, t: float) -> float:
    """y(t) of tau y' = gain u - y, y(0) = y0, for a constant u."""
    return gain * u + (y0 - gain * u) * math.exp(-t / tau)


def build_lag(dest: Path, *, units: dict[str, tuple[str, str | None, str | None]] | None = None,
              unit_definitions: dict[str, dict[str, str]] | None = None) -> Path:
    """Build Lag.fmu (FMI 2.0 co-simulation, pythonfmu) into ``dest``; its path."""
    from pythonfmu.builder import FmuBuilder

    dest.mkdir(parents=True, exist_ok=True)
    script = dest / "lag.py"
    script.write_text(LAG_SOURCE)
    fmu = Path(FmuBuilder.build_FMU(script, dest=dest))
    _describe(fmu, LAG_UNITS if units is None else units,
              LAG_UNIT_DEFINITIONS if unit_definitions is None else unit_definitions)
    return fmu


def _describe(fmu: Path, units: dict[str, tuple[str, str | None, str | None]],
              definitions: dict[str, dict[str, str]]) -> None:
    """Write units, bounds and the variability of discrete variables into ``fmu``'s modelDescription.xml."""
    with zipfile.ZipFile(fmu) as archive:
        entries = {info: archive.read(info.filename) for info in archive.infolist()}
    md_info = next(info for info in entries if info.filename == "modelDescription.xml")
    root = ET.fromstring(entries[md_info])
    if definitions:
        unit_defs = ET.Element("UnitDefinitions")
        for name, base in definitions.items():
            unit = ET.SubElement(unit_defs, "Unit", name=name)
            ET.SubElement(unit, "BaseUnit", base)
        # the schema's order: CoSimulation, UnitDefinitions, TypeDefinitions, LogCategories, ..., ModelVariables
        after = next(e for e in root if e.tag in ("TypeDefinitions", "LogCategories", "DefaultExperiment",
                                                  "ModelVariables"))
        root.insert(list(root).index(after), unit_defs)
    for var in root.iter("ScalarVariable"):
        kind = var[0]
        if kind.tag in ("Integer", "Boolean", "String") and var.get("causality") == "output":
            var.set("variability", "discrete")
        if var.get("name") in units:
            unit, low, high = units[var.get("name")]
            kind.set("unit", unit)
            if low is not None:
                kind.set("min", low)
            if high is not None:
                kind.set("max", high)
    entries[md_info] = ET.tostring(root, encoding="utf-8", xml_declaration=True)
    tmp = fmu.with_suffix(".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as archive:
        for info, data in entries.items():
            archive.writestr(info, data)
    tmp.replace(fmu)


# -- FMI 3.0, from C sources: model exchange and co-simulation ---------------------------------------------------

SOURCES = Path(__file__).resolve().parent / "fmu_sources"
LAG3_TOKEN = "{5e1c2a7e-4f0b-4c8e-9d6a-0a1b2c3d4e5f}"
LAG3_DESCRIPTION = f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="Lag3" instantiationToken="{LAG3_TOKEN}"
    description="A first-order lag: tau dy/dt = k u - y, y(0) = y0 (k: gain, doubled in mode doubled)">
  <ModelExchange modelIdentifier="Lag3" needsCompletedIntegratorStep="false"/>
  <CoSimulation modelIdentifier="Lag3" canHandleVariableCommunicationStepSize="true"/>
  <UnitDefinitions>
    <Unit name="m"><BaseUnit m="1"/></Unit>
    <Unit name="s"><BaseUnit s="1"/></Unit>
    <Unit name="m/s"><BaseUnit m="1" s="-1"/></Unit>
  </UnitDefinitions>
  <TypeDefinitions>
    <EnumerationType name="Mode">
      <Item name="normal" value="1"/>
      <Item name="doubled" value="2"/>
    </EnumerationType>
  </TypeDefinitions>
  <LogCategories>
    <Category name="logStatusError"/>
  </LogCategories>
  <DefaultExperiment startTime="0" stopTime="3" stepSize="0.01"/>
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>
    <Float64 name="tau" valueReference="1" causality="parameter" variability="fixed" unit="s" start="2" min="0.001"/>
    <Float64 name="gain" valueReference="2" causality="parameter" variability="fixed" start="1.5"/>
    <Float64 name="y0" valueReference="3" causality="parameter" variability="fixed" unit="m" start="0"/>
    <Float64 name="u" valueReference="4" causality="input" unit="m" start="0"/>
    <Float64 name="y" valueReference="5" causality="output" unit="m" initial="calculated"/>
    <Float64 name="der(y)" valueReference="6" causality="local" unit="m/s" derivative="5" initial="calculated"/>
    <Enumeration name="mode" valueReference="7" declaredType="Mode" causality="parameter" variability="fixed"
        start="1"/>
  </ModelVariables>
  <ModelStructure>
    <Output valueReference="5"/>
    <ContinuousStateDerivative valueReference="6"/>
    <InitialUnknown valueReference="5"/>
    <InitialUnknown valueReference="6"/>
  </ModelStructure>
</fmiModelDescription>
"""
LAG3_BUILD = """<?xml version="1.0" encoding="UTF-8"?>
<fmiBuildDescription fmiVersion="3.0">
  <BuildConfiguration modelIdentifier="Lag3">
    <SourceFileSet language="C99">
      <SourceFile name="lag3.c"/>
      <SourceFile name="unsupported.c"/>
      <PreprocessorDefinition name="INSTANTIATION_TOKEN" value="&quot;{token}&quot;"/>
    </SourceFileSet>
  </BuildConfiguration>
</fmiBuildDescription>
"""


def build_lag3(dest: Path) -> Path:
    """Build Lag3.fmu (FMI 3.0, model exchange and co-simulation) into ``dest`` from the C sources of
    ``fmu_sources/``, compiled by fmpy's own tooling (``fmpy.build``: CMake and the C compiler); its path.

    Skips the calling test without C and C++ compilers (``make fmu-tools`` installs gcc and g++)."""
    from fmpy.build import build_platform_binary

    if shutil.which("cc") is None or shutil.which("c++") is None:
        import pytest

        pytest.skip("no C and C++ compilers to build the FMI 3.0 FMU with CMake (make fmu-tools)")

    root = dest / "Lag3"
    (root / "sources").mkdir(parents=True, exist_ok=True)
    (root / "modelDescription.xml").write_text(LAG3_DESCRIPTION)
    (root / "sources" / "buildDescription.xml").write_text(LAG3_BUILD.format(token=LAG3_TOKEN))
    for name in ("lag3.c", "unsupported.c"):
        (root / "sources" / name).write_text((SOURCES / name).read_text())
    build_platform_binary(root, build_dir=_fresh(dest / "Lag3-build"))
    fmu = dest / "Lag3.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as archive:
        for path in sorted(root.rglob("*")):
            if path.is_file():
                archive.write(path, path.relative_to(root).as_posix())
    return fmu


def _fresh(path: Path) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    return path


# -- FMI 2.0 model exchange, from C sources ------------------------------------------------------------------------

LAG2_GUID = "{8d3b6f0e-2c41-4a7e-b5d9-1f2e3a4b5c6d}"
LAG2_DESCRIPTION = f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="Lag2" guid="{LAG2_GUID}" numberOfEventIndicators="0"
    description="A first-order lag: tau dy/dt = k u - y, y(0) = y0 (k: gain, doubled in mode doubled)">
  <ModelExchange modelIdentifier="Lag2">
    <SourceFiles><File name="lag2.c"/><File name="unsupported2.c"/></SourceFiles>
  </ModelExchange>
  <UnitDefinitions>
    <Unit name="m"><BaseUnit m="1"/></Unit>
    <Unit name="mm"><BaseUnit m="1" factor="0.001"/></Unit>
    <Unit name="s"><BaseUnit s="1"/></Unit>
    <Unit name="m/s"><BaseUnit m="1" s="-1"/></Unit>
  </UnitDefinitions>
  <TypeDefinitions>
    <SimpleType name="Mode">
      <Enumeration><Item name="normal" value="1"/><Item name="doubled" value="2"/></Enumeration>
    </SimpleType>
  </TypeDefinitions>
  <LogCategories><Category name="logStatusError"/></LogCategories>
  <DefaultExperiment startTime="0" stopTime="3" stepSize="0.01"/>
  <ModelVariables>
    <ScalarVariable name="tau" valueReference="0" causality="parameter" variability="fixed">
      <Real unit="s" start="2" min="0.001"/></ScalarVariable>
    <ScalarVariable name="gain" valueReference="1" causality="parameter" variability="fixed">
      <Real start="1.5"/></ScalarVariable>
    <ScalarVariable name="y0" valueReference="2" causality="parameter" variability="fixed">
      <Real unit="m" start="0"/></ScalarVariable>
    <ScalarVariable name="u" valueReference="3" causality="input"><Real unit="m" start="0"/></ScalarVariable>
    <ScalarVariable name="y" valueReference="4" causality="output" initial="calculated"><Real unit="m"/>
      </ScalarVariable>
    <ScalarVariable name="der(y)" valueReference="5" causality="local" initial="calculated">
      <Real unit="m/s" derivative="5"/></ScalarVariable>
    <ScalarVariable name="y_mm" valueReference="6" causality="output" initial="calculated"><Real unit="mm"/>
      </ScalarVariable>
    <ScalarVariable name="mode" valueReference="7" causality="parameter" variability="fixed">
      <Enumeration declaredType="Mode" start="1"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs><Unknown index="5"/><Unknown index="7"/></Outputs>
    <Derivatives><Unknown index="6"/></Derivatives>
    <InitialUnknowns><Unknown index="5"/><Unknown index="6"/><Unknown index="7"/></InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""


def build_lag2(dest: Path) -> Path:
    """Build Lag2.fmu (FMI 2.0 model exchange) into ``dest`` from ``fmu_sources/lag2.c``, like :func:`build_lag3`."""
    from fmpy.build import build_platform_binary

    if shutil.which("cc") is None or shutil.which("c++") is None:
        import pytest

        pytest.skip("no C and C++ compilers to build the FMI 2.0 FMU with CMake (make fmu-tools)")
    root = dest / "Lag2"
    (root / "sources").mkdir(parents=True, exist_ok=True)
    (root / "modelDescription.xml").write_text(LAG2_DESCRIPTION)
    (root / "sources" / "guid.h").write_text(f'#define GUID "{LAG2_GUID}"\n')
    for name in ("lag2.c", "unsupported2.c"):
        (root / "sources" / name).write_text((SOURCES / name).read_text())
    build_platform_binary(root, build_dir=_fresh(dest / "Lag2-build"))
    fmu = dest / "Lag2.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as archive:
        for path in sorted(root.rglob("*")):
            if path.is_file():
                archive.write(path, path.relative_to(root).as_posix())
    return fmu
