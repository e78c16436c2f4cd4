"""OpenMDAO's side of the Philote interop tests: run by .venv-interop's Python (OpenMDAO, philote-mdo), never by Loom's.

    python om_sellar.py mda D1_ADDRESS D2_ADDRESS     the Sellar MDA by NonlinearBlockGS over two remote disciplines
    python om_sellar.py optimize ADDRESS              SLSQP over one remote discipline (z1, z2, x) -> (f, g1, g2)
    python om_sellar.py partials ADDRESS VALUES       OpenMDAO's own check of a remote discipline's partials
    python om_sellar.py evaluate ADDRESS VALUES       one evaluation of a remote discipline at VALUES (JSON)
    python om_sellar.py units < UNITS.json            OpenMDAO's factor and offset of each unit

Each prints one JSON object on stdout.  Nothing of Loom is imported: the only contact is Philote's wire.
"""

import json
import sys

import grpc
import numpy as np
import openmdao.api as om
from philote_mdo.openmdao import RemoteExplicitComponent


def mda(d1: str, d2: str) -> dict:
    prob = om.Problem()
    model = prob.model
    model.add_subsystem("d1", RemoteExplicitComponent(channel=grpc.insecure_channel(d1)), promotes=["*"])
    model.add_subsystem("d2", RemoteExplicitComponent(channel=grpc.insecure_channel(d2)), promotes=["*"])
    model.nonlinear_solver = om.NonlinearBlockGS(atol=1e-14, rtol=1e-14, maxiter=200, iprint=0)
    model.linear_solver = om.DirectSolver()
    model.set_input_defaults("x", 1.0)
    model.set_input_defaults("z1", 5.0)
    model.set_input_defaults("z2", 2.0)
    prob.setup()
    prob.run_model()
    return {"y1": float(prob.get_val("y1")[0]), "y2": float(prob.get_val("y2")[0]),
            "iterations": model.nonlinear_solver._iter_count}


def optimize(address: str) -> dict:
    prob = om.Problem()
    model = prob.model
    model.add_subsystem("sellar", RemoteExplicitComponent(channel=grpc.insecure_channel(address)), promotes=["*"])
    model.set_input_defaults("z1", 5.0)
    model.set_input_defaults("z2", 2.0)
    model.set_input_defaults("x", 1.0)
    prob.driver = om.ScipyOptimizeDriver(optimizer="SLSQP", tol=1e-9, maxiter=100, disp=False)
    model.add_design_var("z1", lower=-10.0, upper=10.0)
    model.add_design_var("z2", lower=0.0, upper=10.0)
    model.add_design_var("x", lower=0.0, upper=10.0)
    model.add_objective("f")
    model.add_constraint("g1", upper=0.0)
    model.add_constraint("g2", upper=0.0)
    prob.setup()
    result = prob.run_driver()
    return {"success": bool(result.success), "f": float(prob.get_val("f")[0]), "z1": float(prob.get_val("z1")[0]),
            "z2": float(prob.get_val("z2")[0]), "x": float(prob.get_val("x")[0]),
            "g1": float(prob.get_val("g1")[0]), "g2": float(prob.get_val("g2")[0])}


def partials(address: str, values: str) -> dict:
    """OpenMDAO's finite differences against the partials the discipline gives, at ``values`` (JSON)."""
    prob = om.Problem()
    prob.model.add_subsystem("c", RemoteExplicitComponent(channel=grpc.insecure_channel(address)), promotes=["*"])
    prob.setup()
    for name, value in json.loads(values).items():
        prob.set_val(name, value)
    prob.run_model()
    data = prob.check_partials(out_stream=None, method="fd", step=1e-7, form="central")
    out = {"outputs": _outputs(prob)}
    for (of, wrt), d in data["c"].items():
        out[f"{of},{wrt}"] = {"given": np.asarray(d["J_fwd"]).tolist(), "fd": np.asarray(d["J_fd"]).tolist()}
    return out


def evaluate(address: str, values: str) -> dict:
    """The discipline's outputs at ``values`` (JSON; inputs not given are OpenMDAO's default, 1)."""
    prob = om.Problem()
    prob.model.add_subsystem("c", RemoteExplicitComponent(channel=grpc.insecure_channel(address)), promotes=["*"])
    prob.setup()
    for name, value in json.loads(values).items():
        prob.set_val(name, value)
    prob.run_model()
    return _outputs(prob)


def _outputs(prob: om.Problem) -> dict:
    return {meta["prom_name"]: np.asarray(meta["val"]).tolist()
            for _, meta in prob.model.list_outputs(out_stream=None, prom_name=True)}


def units(pairs: list) -> dict:
    """Each OpenMDAO unit's factor and offset to its SI base, by OpenMDAO's own unit library."""
    from openmdao.utils.units import _find_unit

    out = {}
    for text in pairs:
        unit = _find_unit(text)
        out[text] = {"factor": unit._factor, "offset": unit._offset,
                     "powers": list(unit._powers)}
    return out


if __name__ == "__main__":
    command, *rest = sys.argv[1:]
    if command == "units":
        result = units(json.loads(sys.stdin.read()))
    else:
        result = {"mda": mda, "optimize": optimize, "partials": partials, "evaluate": evaluate}[command](*rest)
    print(json.dumps(result))
