"""ProMP operations: ``fit_promp``, ``condition_promp`` and ``promp_trajectory``.

The wire form of a ProMP (:class:`ProMPModel`) mirrors ``ProMP.to_dict`` with array
fields, so the binary encoding carries mean and covariance as raw buffers.
"""

from __future__ import annotations

import collections
import contextlib
import hashlib
import threading
import weakref
from collections.abc import Iterator, Sequence
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    BeforeValidator,
    Field,
    ModelWrapValidatorHandler,
    ValidationInfo,
    model_validator,
)

from promplan.errors import InvalidInputError
from promplan.service.errors import InvalidRequest
from promplan.service.operations import Context, Operation
from promplan.service.reuse import MAX_KEY_BYTES, ReuseCache, json_decoded
from promplan.service.schemas import (
    MAX_ARRAY_ELEMENTS,
    Array3,
    Flag,
    Integer,
    Matrix,
    Model,
    Real,
    RecordVersion,
    Vector,
    construct,
    refuse_non_number,
)
from promplan.solvers.promp import Observation, ProMP, fit_promp
from promplan.validation import check_covariance, freeze

__all__ = [
    "REPLY_ELEMENT_COST",
    "ConditionPrompReply",
    "ConditionPrompRequest",
    "FitPrompReply",
    "FitPrompRequest",
    "ObservationModel",
    "ProMPModel",
    "TrajectoryReply",
    "TrajectoryRequest",
    "check_fit_size",
    "check_output_size",
    "condition_reply",
    "conditioning_cost",
    "model_from_promp",
    "promp_from_model",
    "under_field",
]


class BasisModel(Model):
    """Gaussian basis: ``n_basis`` centres in phase with a shared ``width``."""

    n_basis: Integer = Field(ge=1, le=10_000)
    centers: Vector
    width: Real = Field(gt=0)


class ProMPModel(Model):
    """A ProMP on the wire: ``ProMP.to_dict`` (which can be sent as it is) with arrays.

    Shapes: ``mean (M,)``, ``cov (M, M)``, ``noise_cov (d, d)``, ``projection
    (d N_f, M)`` or null, ``offset (d N_f,)`` or null; ``duration`` [s].
    """

    type: Literal["promplan.promp"] = Field(
        default="promplan.promp", description="record tag of ProMP.to_dict (optional)")
    version: RecordVersion = Field(default=1, description="record version (optional)")
    basis: BasisModel
    n_dofs: Integer = Field(ge=1, le=1_000)
    mean: Vector
    cov: Matrix
    noise_cov: Matrix
    projection: Matrix | None = None
    offset: Vector | None = None
    duration: Real = Field(default=1.0, gt=0)

    @model_validator(mode="wrap")
    @classmethod
    def _reuse(cls, value: Any, handler: ModelWrapValidatorHandler[ProMPModel],
               info: ValidationInfo) -> ProMPModel:
        """A prior sent again in JSON, equal to the last bit, is validated once
        (:mod:`promplan.service.reuse`)."""
        if info.mode != "python" or not json_decoded(info.context):
            return handler(value)
        return _VALIDATED.validate(value, handler)


def _fingerprint(value: dict[str, Any]) -> tuple[Any, ...] | None:
    """A few of a wire ProMP's numbers (equal ProMPs, equal fingerprints); None for a
    prior whose key would exceed :data:`~promplan.service.reuse.MAX_KEY_BYTES` (its
    ``M^2`` covariance entries take 9 bytes each: serialising it only to drop the key
    made such requests 1.4x slower)."""
    mean, cov = value["mean"], value["cov"]
    if 9 * len(cov) * len(cov) > MAX_KEY_BYTES:
        return None
    return (value.get("n_dofs"), len(mean), mean[0], mean[-1], cov[-1][-1])


#: Validated wire ProMPs by their plain input's content.
_VALIDATED: ReuseCache[ProMPModel] = ReuseCache(_fingerprint)

#: A derivative order 0, 1 or 2 (a JSON boolean is refused, not read as 0 or 1).
Derivative = Annotated[Literal[0, 1, 2], BeforeValidator(refuse_non_number)]

#: Library ProMPs built from wire models, by content digest (most recent last).
_BUILT: collections.OrderedDict[bytes, ProMP] = collections.OrderedDict()
_BUILT_LOCK = threading.Lock()
#: How many built ProMPs are kept (a service conditions the same priors again and again).
BUILT_CACHE_SIZE = 32


def _digest(m: ProMPModel) -> bytes:
    """Digest of everything a wire ProMP holds (equal digests: equal ProMPs), memoised
    for the model object (a reused one, :data:`_VALIDATED`, is hashed once)."""
    memo = _DIGESTS.get(id(m))
    if memo is not None and memo[0]() is m:
        return memo[1]
    digest = _content_digest(m)
    key = id(m)
    _DIGESTS[key] = (weakref.ref(m, lambda _ref: _DIGESTS.pop(key, None)), digest)
    return digest


#: Digests of live wire models by ``id`` (with a weak reference telling the object).
_DIGESTS: dict[int, tuple[weakref.ref[ProMPModel], bytes]] = {}


def _content_digest(m: ProMPModel) -> bytes:
    """SHA-256 (hardware-accelerated on x86-64: 1.8x blake2b here) of the model's fields."""
    h = hashlib.sha256()
    b = m.basis
    h.update(repr((b.n_basis, b.width, m.n_dofs, m.duration, m.mean.shape, m.cov.shape,
                   m.noise_cov.shape, None if m.projection is None else m.projection.shape,
                   None if m.offset is None else m.offset.shape)).encode())
    for arr in (b.centers, m.mean, m.cov, m.noise_cov, m.projection, m.offset):
        if arr is not None:
            h.update(np.ascontiguousarray(arr).data)
    return h.digest()


def promp_from_model(m: ProMPModel, field: str = "promp") -> ProMP:
    """The library ProMP of a wire model (validated by ``ProMP.from_dict``); its
    validation errors name the argument under ``field`` (``promp.cov``).

    ProMPs are immutable, so the last :data:`BUILT_CACHE_SIZE` built ones are kept by
    content digest and shared: conditioning one prior on many goals rebuilds and
    re-validates it once (the request's schema validation still runs every time).
    """
    key = _digest(m)
    with _BUILT_LOCK:
        built = _BUILT.get(key)
        if built is not None:
            _BUILT.move_to_end(key)
            return built
    basis = m.basis
    data: dict[str, Any] = {  # model_dump(mode="python") without its per-field calls
        "basis": {"n_basis": basis.n_basis, "centers": basis.centers, "width": basis.width},
        "n_dofs": m.n_dofs, "mean": m.mean, "cov": m.cov, "noise_cov": m.noise_cov,
        "projection": m.projection, "offset": m.offset, "duration": m.duration}
    with under_field(field):
        built = ProMP.from_dict(data)
        # once per distinct prior (it is cached); round-off is judged on the scale of the
        # mean and the noise, which exact conditioning leaves (it zeroes the covariance)
        m_max = float(np.max(np.abs(built.mean), initial=0.0))  # (m_max ** 2 may raise)
        atol = 1e-10 * (m_max * m_max + float(np.max(np.abs(built.noise_cov), initial=0.0)))
        check_covariance("cov", built.cov, atol=atol)
        check_covariance("noise_cov", built.noise_cov)
    with _BUILT_LOCK:
        _BUILT[key] = built
        while len(_BUILT) > BUILT_CACHE_SIZE:
            _BUILT.popitem(last=False)
    return built


@contextlib.contextmanager
def under_field(field: str) -> Iterator[None]:
    """Re-raise a library ``InvalidInputError`` with its argument under ``field``
    (``mean`` -> ``promp.mean``), so the wire error names the request's field path."""
    try:
        yield
    except InvalidInputError as exc:
        raise InvalidInputError(f"{field}.{exc.argument}", exc.expected, exc.got) from exc


def model_from_promp(p: ProMP) -> ProMPModel:
    """The wire model of a library ProMP.

    Built without re-validation: a ProMP's arrays are read-only float64 of the shapes
    the model declares (the codec still refuses a non-finite value when it is sent).
    """
    basis = construct(BasisModel, n_basis=int(p.basis.n_basis),
                      centers=p.basis.center_values, width=float(p.basis.widths[0]))
    return construct(
        ProMPModel, type="promplan.promp", version=1, basis=basis, n_dofs=int(p.n_dofs),
        mean=p.mean, cov=p.cov, noise_cov=p.noise_cov, projection=p.projection,
        offset=p.offset, duration=float(p.duration))


class ObservationModel(Model):
    """One observation (see ``promplan.solvers.promp.Observation``).

    ``value (k,)`` at ``phase`` in [0, 1] for ``dofs`` (null: all d), ``derivative`` 0/1/2,
    ``noise`` a variance, a (k, k) covariance, or null/0 for exact conditioning.
    """

    phase: Real = Field(ge=0.0, le=1.0)
    value: Vector
    dofs: list[Integer] | None = None
    derivative: Derivative = 0
    noise: Real | Matrix | None = None

    def to_observation(self) -> Observation:
        """The library observation (validated; its errors name ``observation.<field>``,
        see :func:`observations_from_models` for the request's path)."""
        return Observation(self.phase, self.value,
                           None if self.dofs is None else tuple(self.dofs),
                           self.derivative, self.noise)


def observations_from_models(models: Sequence[ObservationModel],
                             field: str) -> list[Observation]:
    """The library observations of a request's list ``field`` (``observations``,
    ``via_points``); a library validation error names ``<field>[i].<name>`` (the
    library says ``observation.noise``, which is no path of the request)."""
    out = []
    for i, model in enumerate(models):
        try:
            out.append(model.to_observation())
        except InvalidInputError as exc:
            name = exc.argument.removeprefix("observation").lstrip(".")
            raise InvalidInputError(f"{field}[{i}]" + (f".{name}" if name else ""),
                                    exc.expected, exc.got) from exc
    return out


class FitPrompRequest(Model):
    """Demonstrations ``demos`` (each (n_j, d)), ``n_basis`` per DoF, ``method``
    "ridge" or "em", optional per-demo ``weights (N,)`` and ``duration`` [s];
    EM stops after ``max_iter`` iterations or a relative gain below ``tol`` (0: never);
    ``cov_floor`` is the relative eigenvalue floor of the weight covariance (raise it,
    e.g. to 1e-4, when few demonstrations must be conditioned on many constraints)."""

    demos: list[Matrix] = Field(min_length=1, max_length=100_000)
    n_basis: Integer = Field(default=20, ge=1, le=1_000)
    method: Literal["ridge", "em"] = "ridge"
    weights: Vector | None = None
    duration: Real = Field(default=1.0, gt=0)
    max_iter: Integer = Field(default=100, ge=1, le=10_000)
    tol: Real = Field(default=1e-7, ge=0, lt=1)
    cov_floor: Real = Field(default=1e-6, gt=0, lt=1)


class FitPrompReply(Model):
    """The fitted ProMP and fit diagnostics (EM objective per iteration)."""

    promp: ProMPModel
    log_likelihood: list[float]
    n_iter: Integer
    converged: Flag


def fit(request: FitPrompRequest, context: Context) -> FitPrompReply:
    """Fit a full-weight ProMP (ridge or EM, math.md ProMP fitting)."""
    check_fit_size(request.demos, request.n_basis)
    context.check_deadline("fit_promp")
    result = fit_promp(list(request.demos), request.n_basis, method=request.method,
                       weights=request.weights, duration=request.duration,
                       max_iter=request.max_iter, tol=request.tol,
                       cov_floor=request.cov_floor, deadline=context.solver_deadline)
    return FitPrompReply(promp=model_from_promp(result.promp),
                         log_likelihood=[float(v) for v in result.log_likelihood],
                         n_iter=int(result.n_iter), converged=bool(result.converged))


class ConditionPrompRequest(Model):
    """Condition ``promp`` on ``observations``; with ``n_steps`` > 0 the reply also holds
    the posterior mean and standard deviation on ``linspace(0, 1, n_steps)``."""

    promp: ProMPModel
    observations: list[ObservationModel] = Field(min_length=1, max_length=10_000)
    n_steps: Integer = Field(default=0, ge=0, le=100_000)


class ConditionPrompReply(Model):
    """Posterior ProMP, residual per observation, jitter, and optional mean/std (n, d)."""

    promp: ProMPModel
    residuals: list[Vector]
    jitter: Real
    mean: Matrix | None = None
    std: Matrix | None = None


def condition_reply(promp: ProMP, residuals: Sequence[np.ndarray], jitter: float,
                    n_steps: int) -> ConditionPrompReply:
    """The reply of a conditioning: the posterior, its residuals and jitter, and with
    ``n_steps`` > 0 its mean and std (n_steps, d) on ``linspace(0, 1, n_steps)``.

    Built without re-validation from the library's results (read-only float64 arrays).
    """
    mean = std = None
    if n_steps:
        phase = np.linspace(0.0, 1.0, n_steps)
        mean = promp.mean_trajectory(phase)
        std = promp.std_trajectory(phase)
    rows = [np.asarray(r, dtype=np.float64) for r in residuals]
    freeze(*rows, *(a for a in (mean, std) if a is not None))
    return construct(ConditionPrompReply, promp=model_from_promp(promp), residuals=rows,
                     jitter=float(jitter), mean=mean, std=std)


#: Multiply-adds one reply element is worth: encoding a float costs about 50-100 ns in
#: JSON (orjson, hot), the time of ~250 multiply-adds at this machine's numpy speed.
REPLY_ELEMENT_COST = 250.0


def conditioning_cost(m: ProMPModel, n_observed: int, n_steps: int) -> float:
    """Multiply-adds of conditioning ``m`` on ``n_observed`` (k) scalars and evaluating
    its mean and std on ``n_steps`` phases, ``W = d N_f`` weights and ``M`` parameters:

    ``M^3 + k M W + k M^2 + k^3`` (projected rows, the gain, the innovation's Cholesky),
    ``W^2 M`` for a projection's weight covariance ``Omega Sigma Omega^T``, and
    ``n_steps W max(W, M)`` for the std (basis rows times the weight covariance), plus
    the reply's ``M^2 + 2 n_steps d`` elements at :data:`REPLY_ELEMENT_COST` each."""
    n_params = int(m.mean.shape[0])
    n_weights = m.n_dofs * m.basis.n_basis
    k = n_observed
    work = (n_params**3 + k * n_params * n_weights + k * n_params**2 + k**3
            + (n_weights**2 * n_params if m.projection is not None else 0)
            + n_steps * n_weights * max(n_weights, n_params))
    return float(work + REPLY_ELEMENT_COST * (n_params**2 + 2 * n_steps * m.n_dofs))


def check_output_size(field: str, n_elements: int) -> None:
    """Refuse, before any work, a request whose reply array would exceed the limit."""
    if n_elements > MAX_ARRAY_ELEMENTS:
        raise InvalidRequest(f"the reply would hold {n_elements} elements in one array, "
                             f"over the limit {MAX_ARRAY_ELEMENTS}: lower {field}",
                             field=f"params.{field}")


def check_fit_size(demos: Sequence[np.ndarray], n_basis: int) -> None:
    """Refuse a fit whose (d N_f)^2 weight covariance would exceed the array limit."""
    n_weights = n_basis * int(demos[0].shape[1])
    check_output_size("n_basis", n_weights * n_weights)


def _condition_cost(request: ConditionPrompRequest) -> float:
    k = sum(int(o.value.shape[0]) for o in request.observations)
    return conditioning_cost(request.promp, k, request.n_steps)


def condition(request: ConditionPrompRequest, context: Context) -> ConditionPrompReply:
    """Exact or noisy conditioning of a ProMP (math.md ProMP conditioning)."""
    check_output_size("n_steps", request.n_steps * request.promp.n_dofs)
    promp = promp_from_model(request.promp)
    observations = observations_from_models(request.observations, "observations")
    context.check_deadline("condition_promp")
    result = promp.condition(observations)
    return condition_reply(result.promp, result.residuals, result.jitter, request.n_steps)


class TrajectoryRequest(Model):
    """Mean and std of ``promp`` on ``linspace(0, 1, n_steps)`` (``derivative`` 0/1/2),
    plus ``n_samples`` sampled trajectories drawn with ``seed``."""

    promp: ProMPModel
    n_steps: Integer = Field(default=100, ge=1, le=100_000)
    derivative: Derivative = 0
    n_samples: Integer = Field(default=0, ge=0, le=10_000)
    seed: Integer = 0
    include_noise: Flag = True


def _trajectory_cost(request: TrajectoryRequest) -> float:
    """Mean and std as :func:`conditioning_cost`, plus each sample: its draw and basis
    product ``M^2 + n_steps d N_f`` and its ``n_steps d`` reply elements."""
    m = request.promp
    n_weights = m.n_dofs * m.basis.n_basis
    per_sample = (m.mean.shape[0] ** 2 + request.n_steps * n_weights
                  + REPLY_ELEMENT_COST * request.n_steps * m.n_dofs)
    return conditioning_cost(m, 0, request.n_steps) + request.n_samples * per_sample


class TrajectoryReply(Model):
    """``phase (n,)``, ``mean (n, d)``, ``std (n, d)``, ``samples (n_samples, n, d)``."""

    phase: Vector
    mean: Matrix
    std: Matrix
    samples: Array3 | None = None


def trajectory(request: TrajectoryRequest, context: Context) -> TrajectoryReply:
    """Trajectory distribution of a ProMP."""
    d = request.promp.n_dofs
    check_output_size("n_steps", request.n_steps * d)
    check_output_size("n_samples", request.n_samples * request.n_steps * d)
    promp = promp_from_model(request.promp)
    phase = np.linspace(0.0, 1.0, request.n_steps)
    context.check_deadline("promp_trajectory")
    mean = promp.mean_trajectory(phase, request.derivative)
    std = promp.std_trajectory(phase, request.derivative, include_noise=request.include_noise)
    samples = None
    if request.n_samples:
        samples = promp.sample(request.n_samples, phase, np.random.default_rng(request.seed),
                               derivative=request.derivative,
                               include_noise=request.include_noise)
    return TrajectoryReply(phase=phase, mean=mean, std=std, samples=samples)


OPERATIONS = (
    Operation("fit_promp", "fit a ProMP to demonstrations (ridge or EM)",
              FitPrompRequest, FitPrompReply, fit),
    Operation("condition_promp", "condition a ProMP on via-points (exact or noisy)",
              ConditionPrompRequest, ConditionPrompReply, condition, light=True,
              cost=_condition_cost),
    Operation("promp_trajectory", "mean, std and samples of a ProMP's trajectories",
              TrajectoryRequest, TrajectoryReply, trajectory, light=True,
              cost=_trajectory_cost),
)
