"""A non-door model that publishes a phenotype, for the evolution tests: a vase turned from a profile."""

from __future__ import annotations

import numpy as np

from loom import Blob, Model, ValueType
from loom.models.evolution._phenotype import glb_bytes

#: Points round the vase's axis.
SEGMENTS = 24


class Vase(Model):
    """A surface of revolution about z: ``radii`` at heights evenly spaced from 0 to ``height``."""

    name = "vase"
    version = "1"

    def setup(self) -> None:
        self.add_input("radii", type=ValueType.ARRAY, unit="m", shape=(4,), default=np.array([0.05, 0.08, 0.06, 0.04]),
                       minimum=0.01, maximum=0.3, description="Radius of the profile at each of four heights.")
        self.add_input("height", unit="m", default=0.3, minimum=0.05, maximum=1.0, description="Height of the vase.")
        self.add_output("volume", unit="m**3", description="Volume inside the turned surface (frustums).")
        self.add_output("mesh_glb", type=ValueType.BLOB, media_type="model/gltf-binary",
                        description="The turned surface as a binary glTF.")

    def evaluate(self, inputs):  # noqa: ANN001, ANN201
        r = np.asarray(inputs["radii"], dtype=float)
        h = float(inputs["height"])
        z = np.linspace(0.0, h, r.size)
        a = np.linspace(0.0, 2 * np.pi, SEGMENTS, endpoint=False)
        vertices = np.stack([np.outer(r, np.cos(a)), np.outer(r, np.sin(a)), np.repeat(z[:, None], SEGMENTS, 1)],
                            axis=-1).reshape(-1, 3)
        faces = []
        for i in range(r.size - 1):
            for j in range(SEGMENTS):
                p, q = i * SEGMENTS + j, i * SEGMENTS + (j + 1) % SEGMENTS
                faces += [(p, q, p + SEGMENTS), (q, q + SEGMENTS, p + SEGMENTS)]
        indices = np.asarray(faces, dtype=np.uint32)
        dz = h / (r.size - 1)
        volume = float(np.sum(np.pi * dz / 3 * (r[:-1] ** 2 + r[:-1] * r[1:] + r[1:] ** 2)))
        return {"volume": volume,
                "mesh_glb": Blob("model/gltf-binary", glb_bytes(vertices, indices.tobytes(), name="vase"))}
