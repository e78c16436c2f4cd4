"""EvolutionClient: the evolution service without touching gRPC, for the CLI, tests and benchmarks.

Each method is one RPC and returns its response message (``loom.evolution.v1.evolution_pb2``),
except the ``iter_*`` conveniences, which page through a List RPC to its end, and
:meth:`EvolutionClient.sessions`, their list; a failed call raises the
:class:`loom.LoomError` it stands for.  Variants are named "N" (of the head
generation) or "G.N".  A ``count`` of None asks for the default (8 variants).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence

import grpc

from loom._status import to_exception
from loom.client import DEFAULT_TIMEOUT, channel
from loom.credentials import Credentials
from loom.evolution.v1 import evolution_pb2 as epb
from loom.evolution.v1 import evolution_pb2_grpc

MODES = {"random": epb.MATING_MODE_RANDOM_SELECTION, "average": epb.MATING_MODE_WEIGHTED_AVERAGE}
#: The media type of the form's mesh artifact.
GLB = "model/gltf-binary"


class EvolutionClient:
    """The evolution service at ``address``."""

    def __init__(self, address: str, *, timeout: float = DEFAULT_TIMEOUT, credentials: Credentials | None = None,
                 server_name: str = "evolution") -> None:
        self.address = address
        self.timeout = timeout
        self._channel = channel(address, credentials, server_name=server_name)
        self._stub = evolution_pb2_grpc.EvolutionServiceStub(self._channel)

    def __enter__(self) -> EvolutionClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._channel.close()

    def _call(self, name: str, request):  # noqa: ANN001, ANN202
        try:
            return getattr(self._stub, name)(request, timeout=self.timeout)
        except grpc.RpcError as exc:
            raise to_exception(exc, model="evolution") from exc

    def wait_ready(self, *, timeout: float = 30.0) -> None:
        """Block until the service answers; LoomError after ``timeout``."""
        from loom._exceptions import LoomError

        try:
            grpc.channel_ready_future(self._channel).result(timeout=timeout)
        except grpc.FutureTimeoutError as exc:
            raise LoomError(f"evolution service at {self.address} did not come up within {timeout:g} s") from exc

    # -- sessions ------------------------------------------------------------------
    def _pages(self, name: str, request, items: Callable) -> Iterator:  # noqa: ANN001
        """Every item of a List RPC, page after page: ``items(response)`` are a page's."""
        while True:
            response = self._call(name, request)
            yield from items(response)
            if not response.next_page_token:
                return
            request.page_token = response.next_page_token

    def start(self, spec_yaml: str, *, spec_name: str = "", seed: int | None = None, rate: float | None = None,
              count: int | None = None, check: bool = False, author: str = "",
              momentum: float | None = None, seed_step: bytes | None = None) -> epb.StartSessionResponse:
        """A new session; ``seed_step`` (a STEP file's bytes) seeds it with a designer's surface."""
        request = epb.StartSessionRequest(spec_yaml=spec_yaml, spec_name=spec_name, variant_count=count,
                                          check_verdicts=check, author=author)
        if seed_step is not None:
            request.seed_surface.media_type = "model/step"
            request.seed_surface.data = seed_step
        if seed is not None:
            request.seed = seed
        if rate is not None:
            request.rate = rate
        if momentum is not None:
            request.momentum = momentum
        return self._call("StartSession", request)

    def session(self, session_id: str) -> epb.GetSessionResponse:
        return self._call("GetSession", epb.GetSessionRequest(session_id=session_id))

    def list_sessions(self, *, page_size: int = 0, page_token: str = "") -> epb.ListSessionsResponse:
        """One page of sessions, oldest first (page_size 0: the service's default, 100)."""
        return self._call("ListSessions", epb.ListSessionsRequest(page_size=page_size, page_token=page_token))

    def iter_sessions(self, *, page_size: int = 0) -> Iterator[epb.SessionSummary]:
        """Every session, oldest first, fetched a page at a time."""
        return self._pages("ListSessions", epb.ListSessionsRequest(page_size=page_size), lambda r: r.sessions)

    def sessions(self) -> list[epb.SessionSummary]:
        """Every session, oldest first (every page)."""
        return list(self.iter_sessions())

    # -- operations ----------------------------------------------------------------
    def mutate(self, session_id: str, *, rate: float | None = None, count: int | None = None) -> epb.Generation:
        request = epb.MutateGenerationRequest(session_id=session_id, variant_count=count)
        if rate is not None:
            request.rate = rate
        return self._call("MutateGeneration", request).generation

    def steer(self, session_id: str, ranks: Sequence[tuple[int, float]], *, momentum: float | None = None,
              rate: float | None = None, count: int | None = None) -> epb.Generation:
        request = epb.SteerGenerationRequest(session_id=session_id, variant_count=count,
                                             ranks=[epb.Rank(number=n, weight=w) for n, w in ranks])
        if momentum is not None:
            request.momentum = momentum
        if rate is not None:
            request.rate = rate
        return self._call("SteerGeneration", request).generation

    def select(self, session_id: str, variant: str, *, rate: float | None = None,
               count: int | None = None) -> epb.Generation:
        request = epb.SelectVariantRequest(session_id=session_id, variant=str(variant), variant_count=count)
        if rate is not None:
            request.rate = rate
        return self._call("SelectVariant", request).generation

    def mate(self, session_id: str, parents: Sequence[str], *, mode: str = "random", weights: Sequence[float] = (),
             by_gene: bool = False, count: int | None = None) -> epb.Generation:
        return self._call("MateVariants", epb.MateVariantsRequest(
            session_id=session_id, parents=[str(p) for p in parents], mode=MODES[mode], weights=list(weights),
            by_gene=by_gene, variant_count=count)).generation

    def undo(self, session_id: str, generation: int | None = None) -> epb.Generation:
        request = epb.UndoGenerationRequest(session_id=session_id)
        if generation is not None:
            request.generation = generation
        return self._call("UndoGeneration", request).generation

    def generation(self, session_id: str, generation: int | None = None) -> epb.Generation:
        request = epb.GetGenerationRequest(session_id=session_id)
        if generation is not None:
            request.generation = generation
        return self._call("GetGeneration", request).generation

    def express(self, session_id: str, generation: int | None = None, *, artifacts: bool = True,
                media_types: Sequence[str] = ()) -> epb.ExpressVariantsResponse:
        """The generation's phenotypes: values, and with ``artifacts`` the full view (only ``media_types``, if
        given; every artifact the phenotype model makes, if not)."""
        view = epb.PHENOTYPE_VIEW_FULL if artifacts else epb.PHENOTYPE_VIEW_BASIC
        request = epb.ExpressVariantsRequest(session_id=session_id, view=view, media_types=list(media_types))
        if generation is not None:
            request.generation = generation
        return self._call("ExpressVariants", request)

    def check(self, session_id: str, generation: int | None = None, *, again: bool = False) -> epb.Generation:
        request = epb.CheckVariantsRequest(session_id=session_id, again=again)
        if generation is not None:
            request.generation = generation
        return self._call("CheckVariants", request).generation

    def commit(self, session_id: str, variant: str, *, author: str = "",
               message: str = "") -> epb.CommitVariantResponse:
        return self._call("CommitVariant", epb.CommitVariantRequest(session_id=session_id, variant=str(variant),
                                                                    author=author, message=message))

    def list_lineage(self, session_id: str, *, page_size: int = 0, page_token: str = "") -> epb.ListLineageResponse:
        """One page of the session's generations, by number (page_size 0: the service's default, 100)."""
        return self._call("ListLineage", epb.ListLineageRequest(session_id=session_id, page_size=page_size,
                                                                page_token=page_token))

    def iter_lineage(self, session_id: str, *, page_size: int = 0) -> Iterator[epb.Generation]:
        """Every generation of the session, by number, fetched a page at a time."""
        return self._pages("ListLineage", epb.ListLineageRequest(session_id=session_id, page_size=page_size),
                           lambda r: r.generations)

    def list_operations(self, session_id: str, *, page_size: int = 0,
                        page_token: str = "") -> epb.ListOperationsResponse:
        """One page of the session's operation log, oldest first (page_size 0: the service's default, 100)."""
        return self._call("ListOperations", epb.ListOperationsRequest(session_id=session_id, page_size=page_size,
                                                                      page_token=page_token))

    def iter_operations(self, session_id: str, *, page_size: int = 0) -> Iterator[epb.Operation]:
        """The session's whole operation log, oldest first, fetched a page at a time."""
        return self._pages("ListOperations", epb.ListOperationsRequest(session_id=session_id, page_size=page_size),
                           lambda r: r.operations)

    def contact_sheet(self, session_id: str, generation: int | None = None, *, check: bool = False) -> bytes:
        request = epb.RenderContactSheetRequest(session_id=session_id, check_verdicts=check)
        if generation is not None:
            request.generation = generation
        return bytes(self._call("RenderContactSheet", request).image.data)

    def lock(self, session_id: str, lock: Sequence[str] = (), *, unlock: Sequence[str] = ()) -> epb.Session:
        """Lock genes or groups (by gene name, path or group name) and unlock others; the session after."""
        return self._call("LockGenes", epb.LockGenesRequest(session_id=session_id, lock=list(lock),
                                                            unlock=list(unlock))).session

    def lineage_png(self, session_id: str) -> bytes:
        return bytes(self._call("RenderLineage", epb.RenderLineageRequest(session_id=session_id)).image.data)

    # -- exporting (issue 12, item 6) ----------------------------------------------------
    def export(self, session_id: str, variant: str, *, format: str, printable: bool = False,  # noqa: A002
               scale: float | None = None, wall_thickness_mm: float | None = None,
               resolution: int | None = None) -> epb.ExportVariantResponse:
        """A variant's form as a file (``format`` "step", "stl" or "glb"), nothing committed; the response's
        ``file`` is the blob."""
        formats = {"step": epb.EXPORT_FORMAT_STEP, "stl": epb.EXPORT_FORMAT_STL, "glb": epb.EXPORT_FORMAT_GLB}
        request = epb.ExportVariantRequest(session_id=session_id, variant=str(variant), printable=printable,
                                           format=formats.get(format, epb.EXPORT_FORMAT_UNSPECIFIED))
        if scale is not None:
            request.scale = scale
        if wall_thickness_mm is not None:
            request.wall_thickness_mm = wall_thickness_mm
        if resolution is not None:
            request.resolution = resolution
        return self._call("ExportVariant", request)
