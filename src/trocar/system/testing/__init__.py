"""The component contract's checks, shipped with the library (scikit-learn's ``check_estimator``).

Check a component of your own in three lines::

    from trocar.system.testing import check_leaf_system

    def test_my_filter_keeps_the_contract():
        check_leaf_system(MyFilter(gain=0.5), inputs=[MyInputs(np.array([k, 0.0, 0.0]), k / 100) for k in range(10)])

:func:`check_leaf_system` runs every check of :data:`CHECKS` and raises a
:class:`ContractViolation` (an ``AssertionError``) naming the system, the check and the field
on the first violation:

``declares_records``
    ``Inputs`` (or ``None``) and ``Outputs`` are frozen :class:`~trocar.system.Record` dataclasses.
``rate``
    ``rate_hz`` is a positive finite number of Hz or ``None`` (event-driven).
``initial_output``
    A frozen record of the declared type with read-only arrays.
``outputs``
    On the given inputs: frozen records of the declared type, read-only arrays, finite floats.
``inputs_never_mutated``
    No step changes its input record.
``seeded_runs_identical``
    Two fresh instances give equal outputs over the same inputs.
``on_nan``
    A NaN in each float input field in turn (array elements and scalars such as sample times,
    nested records included) gets the class's declared ``on_nan`` behaviour.
``on_stale``
    A repeated, older or 10 s old sample gets the declared ``on_stale`` behaviour.
``reset``
    After a drive through the inputs with held, NaN and stale samples woven in (the
    state-changing branches: holds, fallbacks, frozen-sample detectors), ``reset()`` gives what
    a fresh instance gives over the same drive.
``no_clock_read``
    No step reads the wall clock (it is made to raise during each step).
``runs_in_diagram``
    In a diagram under :class:`~trocar.system.SimulatedClock`, it steps at its declared rate.

Fresh instances come from ``make(rng)`` if given (a seeded factory), else from
``copy.deepcopy`` of the instance taken before anything steps it. The declarations
(``on_nan``, ``on_stale``) are documented in :mod:`trocar._contract._leaf` and in
``docs/component-checks.md``.

For a test suite, :func:`parametrize_with_checks` gives one pytest case per component and
check, and :func:`discover_leaf_systems` finds every component of the package, so that a test
can fail when one has no representative inputs.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

from trocar.system.testing._checks import CHECKS, STALE_AGE_S, drive_steps
from trocar.system.testing._clock import ClockRead
from trocar.system.testing._discover import DiscoveryWarning, discover_leaf_systems, is_abstract
from trocar.system.testing._subject import Case, ContractViolation, Subject

__all__ = [
    "CHECKS",
    "STALE_AGE_S",
    "Case",
    "ClockRead",
    "ContractViolation",
    "DiscoveryWarning",
    "check_leaf_system",
    "discover_leaf_systems",
    "drive_steps",
    "is_abstract",
    "parametrize_with_checks",
]


def check_leaf_system(
    system,
    inputs: Sequence[Any] | Any = None,
    *,
    make=None,
    checks: Iterable[str] | None = None,
    name: str | None = None,
    seed: int = 0,
) -> None:
    """Check that ``system`` keeps the component contract; raise on the first violation.

    Parameters
    ----------
    system : LeafSystem, Case or None
        The component (not stepped yet), or a :class:`Case` (its ``make`` and ``inputs`` used),
        or ``None`` with ``make``.
    inputs : sequence of records, or callable ``(times_s) -> sequence of records``
        Representative input records, one per step (at least 4), stepped at ``k / rate_hz``
        (``k / 100`` s if event-driven); ``None`` for a periodic source. For an event-driven
        source (an :class:`~trocar.system.ExternalSource`: never stepped), the samples injected.
    make : callable ``(numpy.random.Generator) -> LeafSystem``, optional
        Builds a fresh instance (called with ``numpy.random.default_rng(seed)``); default
        ``copy.deepcopy`` of ``system`` as it was when passed.
    checks : iterable of str, optional
        Names from :data:`CHECKS` to run (default all, in that order).
    name : str, optional
        The name in messages (default the class name).
    seed : int
        Seed of the generator given to ``make``.

    Raises
    ------
    ContractViolation
        The first violation, naming the system, the check and the field.
    ValidationError
        Unusable arguments (no inputs for a system with inputs, an unknown check name).
    """
    from trocar.errors import ValidationError

    names = list(CHECKS) if checks is None else list(checks)
    unknown = [c for c in names if c not in CHECKS]
    if unknown:
        raise ValidationError(f"Expected check names from {', '.join(CHECKS)}, got {unknown}")
    subject = Subject(system, inputs, make=make, name=name, seed=seed)
    for check in names:
        CHECKS[check](subject)


class _Check:
    """One check, callable on a system or a :class:`Case` (the ``check`` of a parametrized test)."""

    def __init__(self, name: str):
        self.name = name

    def __call__(self, system, inputs=None, **kwargs) -> None:
        check_leaf_system(system, inputs, checks=(self.name,), **kwargs)

    def __repr__(self) -> str:
        return self.name


def parametrize_with_checks(systems: Iterable[Any], *, checks: Iterable[str] | None = None):
    """A ``pytest.mark.parametrize("system, check", ...)`` over every component and check.

    Like scikit-learn's ``parametrize_with_checks``::

        @parametrize_with_checks([Case(make_filter, filter_inputs), ConstantSource(record, rate_hz=10.0)])
        def test_contract(system, check):
            check(system)

    Parameters
    ----------
    systems : iterable of Case or LeafSystem
        A :class:`Case` (built lazily, in the test), or an instance of a source (no inputs).
    checks : iterable of str, optional
        Names from :data:`CHECKS` (default all).

    Returns
    -------
    pytest.MarkDecorator
        Test ids ``<case name>-<check>``.
    """
    import pytest  # only where pytest runs: not a dependency of the library

    names = list(CHECKS) if checks is None else list(checks)
    params = []
    for system in systems:
        label = repr(system) if isinstance(system, Case) else type(system).__name__
        params += [pytest.param(system, _Check(c), id=f"{label}-{c}") for c in names]
    return pytest.mark.parametrize("system, check", params)
