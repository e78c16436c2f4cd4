"""The model graph: what depends on what, which models form loops, in which order to run.

Two networkx digraphs are built from the models' interfaces and the connections:

- the *parameter graph*: a node per "model.param"; an edge from each input to
  every output that depends on it (``Interface.depends_on``), and an edge from
  a connection's source output to its target input;
- the *model graph*: a node per model; an edge from a source model to a target
  model carrying the connections between them (edge data ``connections`` and
  ``pairs``, the (target path, source path) pairs).

A *loop* is a strongly connected set of more than one model, or a model that
feeds itself.  :meth:`ModelGraph.schedule` orders the models of a propagation
as stages of units that can run concurrently; a unit is one model, or a loop
whose models are swept in project order until it converges.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import networkx as nx

from ._exceptions import NotFoundError
from .paths import split_path
from .types import Causality, Interface

Unit = tuple[str, ...]


def _endpoints(connection: Any) -> tuple[str, tuple[str, ...]]:
    """(target, sources) of a connection object, or of a ``(target, source or sources)`` pair."""
    if isinstance(connection, tuple):
        target, sources = connection
        return target, (sources,) if isinstance(sources, str) else tuple(sources)
    return connection.target, tuple(connection.sources)


class ModelGraph:
    """The parameter and model graphs of a set of models and their connections.

    ``interfaces`` maps model names to interfaces, in project order (which fixes
    every order this class gives).  ``connections`` are objects with ``target``
    and ``sources`` (a :class:`loom.project.ConnectionDecl` or ``BoundConnection``),
    or plain ``(target, source)`` / ``(target, (source, ...))`` pairs.  A
    connection naming an unknown parameter is a NotFoundError.
    """

    def __init__(self, interfaces: Mapping[str, Interface], connections: Iterable[Any] = ()) -> None:
        #: The model names, in project order.
        self.order: tuple[str, ...] = tuple(interfaces)
        self.interfaces: dict[str, Interface] = dict(interfaces)
        self.connections: tuple[Any, ...] = tuple(connections)
        self._rank = {name: i for i, name in enumerate(self.order)}

        params = nx.DiGraph()
        models = nx.DiGraph()
        for name, interface in self.interfaces.items():
            models.add_node(name)
            for spec in interface.parameters:
                params.add_node(f"{name}.{spec.name}", model=name, param=spec.name, causality=spec.causality)
            for output in interface.outputs:
                for input_name in interface.depends_on(output.name):
                    params.add_edge(f"{name}.{input_name}", f"{name}.{output.name}", kind="dependency")
        for connection in self.connections:
            target, sources = _endpoints(connection)
            for path in (target, *sources):
                if path not in params:
                    raise NotFoundError(f"unknown parameter {path}")
            target_model = params.nodes[target]["model"]
            for source in sources:
                params.add_edge(source, target, kind="connection", connection=connection)
                source_model = params.nodes[source]["model"]
                if not models.has_edge(source_model, target_model):
                    models.add_edge(source_model, target_model, connections=[], pairs=[])
                data = models.edges[source_model, target_model]
                if not any(c is connection for c in data["connections"]):
                    data["connections"].append(connection)
                data["pairs"].append((target, source))
        #: Nodes "model.param" (attributes model, param, causality); dependency and connection edges.
        self.parameter_graph: nx.DiGraph = params
        #: Nodes model names; edges source model -> target model with ``connections`` and ``pairs``.
        self.model_graph: nx.DiGraph = models
        self._loops = sorted(
            (self._ordered(c) for c in nx.strongly_connected_components(models)
             if len(c) > 1 or models.has_edge(next(iter(c)), next(iter(c)))),
            key=lambda unit: self._rank[unit[0]],
        )

    def _ordered(self, members: Iterable[str]) -> Unit:
        return tuple(sorted(members, key=self._rank.__getitem__))

    # -- structure -------------------------------------------------------------------------------------------------
    def loops(self) -> list[Unit]:
        """Every loop, its models in project order; the loops ordered by their first model."""
        return list(self._loops)

    def is_loop(self, unit: Sequence[str]) -> bool:
        """Whether a unit of :meth:`schedule` must be iterated: several models, or one feeding itself."""
        return len(unit) > 1 or self.model_graph.has_edge(unit[0], unit[0])

    def downstream(self, changed_paths: Iterable[str]) -> set[str]:
        """The models to evaluate when the parameters ``changed_paths`` change.

        A model is affected when one of its inputs is reachable from a changed
        path in the parameter graph and some output of the model depends on
        that input.  NotFoundError for an unknown path.
        """
        params = self.parameter_graph
        changed = list(changed_paths)
        for path in changed:
            if path not in params:
                raise NotFoundError(f"unknown parameter {path}")
        reached: set[str] = set(changed)
        for path in changed:
            reached |= nx.descendants(params, path)
        affected: set[str] = set()
        for path in reached:
            node = params.nodes[path]
            if node["causality"] is Causality.INPUT and node["model"] not in affected and any(
                    params.nodes[succ]["model"] == node["model"] for succ in params.successors(path)):
                affected.add(node["model"])
        return affected

    def schedule(self, models: Iterable[str]) -> list[list[Unit]]:
        """Stages of units, in dependency order, for evaluating ``models``.

        Only the connections among ``models`` order them: a model outside the set
        is not evaluated, so it passes no new value on.  The units of a stage can
        run concurrently; each is one model or a loop (models in sweep order).
        Stages and units are in project order where dependencies leave a choice.
        """
        wanted = set(models)
        unknown = sorted(wanted - set(self.order))
        if unknown:
            raise NotFoundError(f"unknown model {', '.join(unknown)}")
        condensed = nx.condensation(self.model_graph.subgraph(wanted))
        stages = []
        for generation in nx.topological_generations(condensed):
            units = [self._ordered(condensed.nodes[n]["members"]) for n in generation]
            stages.append(sorted(units, key=lambda unit: self._rank[unit[0]]))
        return stages

    # -- picture ---------------------------------------------------------------------------------------------------
    def draw(self, path: Path | str, *, title: str = "", format: str = "png") -> None:
        """Write a picture (``format``: png, svg or pdf) of the models and their connections, loops highlighted.

        Models flow left to right in dependency order, a loop's models stacked in
        one column inside a shaded frame; each arrow is labelled with its
        connections, "target param ← source param" (ƒ(...) for an expression).
        """
        _Drawing(self, title).save(path, format=format)

    def _edge_label(self, pairs: list[tuple[str, str]]) -> str:
        """One line per target: "pane_mass ← mass", or "pane_mass ← ƒ(mass, width)" for an expression."""
        grouped: dict[str, list[str]] = {}
        for target, source in pairs:
            grouped.setdefault(target, []).append(source)
        lines = []
        for target, sources in grouped.items():
            connection = self.parameter_graph.edges[sources[0], target]["connection"]
            param, names = split_path(target).name, [split_path(s).name for s in sources]
            if getattr(connection, "expression_text", None):
                lines.append(f"{param} ← ƒ({', '.join(names)})")
            else:
                lines.append(f"{param} ← {names[0]}")
        return "\n".join(lines)


class _Drawing:
    """The picture of a ModelGraph: layout, then matplotlib (Agg, no pyplot)."""

    BOX_W, BOX_H, ROW, SCALE = 2.6, 1.0, 2.2, 0.62  # data units; SCALE is inches per data unit
    INK, LOOP_INK, BOX_FILL, LOOP_FILL, TEXT = "#2f4b7c", "#d9731a", "#eef3fb", "#fdf1e4", "#1b2a41"
    LABEL_FONT = 7.5

    def __init__(self, graph: ModelGraph, title: str) -> None:
        self.graph = graph
        self.title = title
        self.labels = {(u, v): graph._edge_label(d["pairs"]) for u, v, d in graph.model_graph.edges(data=True)}
        longest = max((len(line) for text in self.labels.values() for line in text.split("\n")), default=0)
        # A label is about 0.06 inch a character at 7.5 pt; leave it room between two columns.
        self.column = self.BOX_W + max(2.4, longest * 0.062 / self.SCALE + 0.9)
        self.loop_of = {m: i for i, unit in enumerate(graph._loops) for m in unit}
        self.layout()

    def layout(self) -> None:
        """Columns by topological generation of the condensation; rows by the barycentre of predecessors."""
        g = self.graph
        condensed = nx.condensation(g.model_graph)
        self.position: dict[str, tuple[float, float]] = {}
        self.slot: dict[str, tuple[int, int]] = {}
        for col, generation in enumerate(nx.topological_generations(condensed)):
            units = [g._ordered(condensed.nodes[n]["members"]) for n in generation]

            def barycentre(unit: Unit) -> tuple[float, int]:
                ys = [self.position[p][1] for m in unit for p in g.model_graph.predecessors(m) if p in self.position]
                return (-sum(ys) / len(ys) if ys else 0.0, g._rank[unit[0]])

            members = [m for unit in sorted(units, key=barycentre) for m in unit]
            top = (len(members) - 1) * self.ROW / 2
            for row, name in enumerate(members):
                self.position[name] = (col * self.column, top - row * self.ROW)
                self.slot[name] = (col, row)

    def save(self, path: Path | str, *, format: str = "png") -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from matplotlib.lines import Line2D
        from matplotlib.patches import Patch

        xs = [p[0] for p in self.position.values()] or [0.0]
        ys = [p[1] for p in self.position.values()] or [0.0]
        x0, x1 = min(xs) - self.BOX_W, max(xs) + self.BOX_W
        y0, y1 = min(ys) - self.BOX_H - 0.9, max(ys) + self.BOX_H + (1.3 if self.title else 0.7)
        fig = Figure(figsize=((x1 - x0) * self.SCALE, (y1 - y0) * self.SCALE), dpi=150)
        canvas = FigureCanvasAgg(fig)
        ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        ax.axis("off")
        self.ax, self.renderer = ax, canvas.get_renderer()

        self.draw_loops()
        self.boxes = {name: self.draw_box(name) for name in self.position}
        self.placed = [box.get_window_extent(self.renderer) for box in self.boxes.values()]
        for (source, target), label in self.labels.items():
            self.draw_edge(source, target, label)

        handles = [Line2D([], [], color=self.INK, lw=1.5, label="connection: target ← source")]
        if self.graph._loops:
            handles.append(Patch(facecolor=self.LOOP_FILL, edgecolor=self.LOOP_INK, linestyle="--", label="loop"))
        ax.legend(handles=handles, loc="lower center", ncol=len(handles), frameon=False, fontsize=8)
        if self.title:
            ax.text((x0 + x1) / 2, y1 - 0.35, self.title, ha="center", va="top", fontsize=13, fontweight="bold",
                    color=self.TEXT)
        fig.savefig(path, format=format, bbox_inches="tight", pad_inches=0.15, facecolor="white")

    def draw_loops(self) -> None:
        from matplotlib.patches import FancyBboxPatch

        pad = 0.45
        for i, unit in enumerate(self.graph._loops):
            xs = [self.position[m][0] for m in unit]
            ys = [self.position[m][1] for m in unit]
            left, bottom = min(xs) - self.BOX_W / 2 - pad, min(ys) - self.BOX_H / 2 - pad
            width = max(xs) - min(xs) + self.BOX_W + 2 * pad
            height = max(ys) - min(ys) + self.BOX_H + 2 * pad + 0.35
            self.ax.add_patch(FancyBboxPatch((left, bottom), width, height,
                                             boxstyle="round,pad=0,rounding_size=0.3", facecolor=self.LOOP_FILL,
                                             edgecolor=self.LOOP_INK, linestyle="--", lw=1.2, zorder=0))
            self.ax.text(left + 0.2, bottom + height - 0.15, f"loop {i + 1}", color=self.LOOP_INK, fontsize=8,
                         fontweight="bold", va="top", ha="left", zorder=1)

    def draw_box(self, name: str) -> Any:
        from matplotlib.patches import FancyBboxPatch

        x, y = self.position[name]
        box = FancyBboxPatch((x - self.BOX_W / 2, y - self.BOX_H / 2), self.BOX_W, self.BOX_H,
                             boxstyle="round,pad=0,rounding_size=0.18", facecolor=self.BOX_FILL,
                             edgecolor=self.LOOP_INK if name in self.loop_of else self.INK, lw=1.6, zorder=3)
        self.ax.add_patch(box)
        interface = self.graph.interfaces[name]
        self.ax.text(x, y + 0.14, name, ha="center", va="center", fontsize=11, fontweight="bold", color=self.TEXT,
                     zorder=4)
        self.ax.text(x, y - 0.24, f"{len(interface.inputs)} in · {len(interface.outputs)} out", ha="center",
                     va="center", fontsize=7.5, color="#5a6b85", zorder=4)
        return box

    def draw_edge(self, source: str, target: str, label: str) -> None:
        from matplotlib.patches import FancyArrowPatch

        g = self.graph
        in_loop = source in self.loop_of and self.loop_of.get(source) == self.loop_of.get(target)
        color = self.LOOP_INK if in_loop else self.INK
        if source == target:
            x, y = self.position[source]
            half = self.BOX_W * 0.22
            start, end, rad = (x + half, y + self.BOX_H / 2), (x - half, y + self.BOX_H / 2), 1.4
            patches: dict[str, Any] = {}
        else:
            (c1, r1), (c2, r2) = self.slot[source], self.slot[target]
            skips = abs(c1 - c2) > 1 or (c1 == c2 and abs(r1 - r2) > 1)
            if c1 == c2:
                rad = 0.45 if skips else 0.3
            else:
                rad = 0.3 if skips else 0.15 if g.model_graph.has_edge(target, source) else 0.0
            start, end = self.position[source], self.position[target]
            patches = {"patchA": self.boxes[source], "patchB": self.boxes[target]}
        self.ax.add_patch(FancyArrowPatch(start, end, connectionstyle=f"arc3,rad={rad}", arrowstyle="-|>",
                                          mutation_scale=14, lw=1.5, color=color, shrinkA=2, shrinkB=2, zorder=2,
                                          **patches))
        self.place_label(label, start, end, rad, color, self_loop=source == target)

    def place_label(self, label: str, start: tuple[float, float], end: tuple[float, float], rad: float, color: str,
                    *, self_loop: bool) -> None:
        """Put the label on the arrow where it overlaps no box and no other label."""
        (xa, ya), (xb, yb) = start, end
        # arc3's control point (the axes have equal aspect, so data and display agree).
        cx, cy = (xa + xb) / 2 + rad * (yb - ya), (ya + yb) / 2 - rad * (xb - xa)
        vertical = abs(xb - xa) < 1e-9 and not self_loop
        ha = "center"
        if vertical:
            ha = "right" if cx < xa else "left"
        text = self.ax.text(0, 0, label, ha=ha, va="center", fontsize=self.LABEL_FONT, color=color, zorder=5,
                            bbox={"boxstyle": "round,pad=0.25", "facecolor": "white", "edgecolor": color,
                                  "lw": 0.6, "alpha": 0.95})
        candidates = (0.5,) if self_loop else (0.5, 0.4, 0.6, 0.3, 0.7, 0.25, 0.75)
        extent = None
        for t in candidates:
            px = (1 - t) ** 2 * xa + 2 * t * (1 - t) * cx + t ** 2 * xb
            py = (1 - t) ** 2 * ya + 2 * t * (1 - t) * cy + t ** 2 * yb
            if self_loop:
                py += 0.2
            text.set_position((px, py))
            extent = text.get_window_extent(self.renderer)
            if not any(extent.overlaps(other) for other in self.placed):
                break
        else:
            text.set_position(((xa + 2 * cx + xb) / 4, (ya + 2 * cy + yb) / 4 + (0.2 if self_loop else 0.0)))
            extent = text.get_window_extent(self.renderer)
        self.placed.append(extent)
