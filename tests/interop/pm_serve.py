"""Disciplines served by philote-mdo itself: run by .venv-interop's Python (OpenMDAO, philote-mdo), never Loom's.

    python pm_serve.py paraboloid      philote-mdo's own example (philote_mdo.examples.Paraboloid)
    python pm_serve.py picky           a paraboloid that fails for x < 0 (a failing compute, by name)
    python pm_serve.py furlong         an input in furlongs: a unit that has no Loom equivalent

Each prints "serving on 127.0.0.1:PORT" once it listens, then serves until SIGTERM.
"""

import signal
import sys
import threading
from concurrent import futures

import grpc
import philote_mdo.general as pmdo
from philote_mdo.examples import Paraboloid


class Picky(Paraboloid):
    def compute(self, inputs, outputs):
        if inputs["x"][0] < 0:
            raise ValueError(f"x = {inputs['x'][0]} is negative")
        super().compute(inputs, outputs)


class Furlong(pmdo.ExplicitDiscipline):
    def setup(self):
        self.add_input("d", shape=(1,), units="furlong")
        self.add_output("twice", shape=(1,), units="furlong")

    def compute(self, inputs, outputs):
        outputs["twice"] = 2 * inputs["d"]


DISCIPLINES = {"paraboloid": Paraboloid, "picky": Picky, "furlong": Furlong}

server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
pmdo.ExplicitServer(discipline=DISCIPLINES[sys.argv[1]]()).attach_to_server(server)
port = server.add_insecure_port("127.0.0.1:0")
server.start()
stop = threading.Event()
signal.signal(signal.SIGTERM, lambda *_: stop.set())
print(f"serving on 127.0.0.1:{port}", flush=True)
stop.wait()
server.stop(grace=1).wait()
