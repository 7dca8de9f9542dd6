"""The checks of the component contract, one function each: ``check(subject)`` raises a
:class:`~trocar.system.testing.ContractViolation` on the first violation."""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np

from trocar._contract._leaf import check_rate, nan_behaviour
from trocar._contract._records import records_equal, why_not_contract_record
from trocar.errors import TrocarError
from trocar.system._diagram import DiagramBuilder
from trocar.system._executor import SimulatedClock
from trocar.system._recorder import ConstantSource
from trocar.system.testing._clock import no_clock_reads
from trocar.system.testing._subject import Subject, clone, first_difference
from trocar.system.testing._variants import (
    dotted,
    float_paths,
    leaves,
    path_name,
    stamp_paths,
    with_nan,
    with_stamps_shifted,
)

#: Age given to a stale sample by the ``on_stale`` checks (s).
STALE_AGE_S = 10.0


# ----------------------------------------------------------------------------- output records


def _check_record(s: Subject, check: str, out, what: str, *, finite: bool) -> None:
    """``out`` is a frozen record of the declared output type with read-only arrays (and, if
    ``finite``, no NaN: arrays all finite or all ``-inf``, scalars finite or ``-inf``)."""
    tp = s.system.output_type()
    if not isinstance(out, tp):
        raise s.fail(check, f"{what} is a {type(out).__name__}, the declared Outputs is {tp.__name__}")
    fields = dataclasses.fields(out)
    if fields:
        try:
            setattr(out, fields[0].name, getattr(out, fields[0].name))
        except dataclasses.FrozenInstanceError:
            pass
        else:
            raise s.fail(check, f"{what} is not frozen (a field could be set)", fields[0].name)
    for path, v in leaves(out):
        if isinstance(v, np.ndarray):
            if v.flags.writeable:
                raise s.fail(check, f"{what} holds a writeable array", dotted(path))
            if finite and v.dtype.kind == "f" and not (np.all(np.isfinite(v)) or np.all(np.isneginf(v))):
                raise s.fail(check, f"{what} is not finite on clean inputs: {v.tolist()}", dotted(path))
        elif finite and isinstance(v, float) and not (math.isfinite(v) or v == -math.inf):
            raise s.fail(check, f"{what} is not finite on clean inputs: {v}", dotted(path))


def _all_finite(out) -> str | None:
    """The path of the first non-finite float leaf of ``out`` (``-inf`` stamps allowed), or ``None``."""
    for path, v in leaves(out):
        if isinstance(v, np.ndarray) and v.dtype.kind == "f":
            if not (np.all(np.isfinite(v)) or np.all(np.isneginf(v))):
                return dotted(path)
        elif isinstance(v, float) and not (math.isfinite(v) or v == -math.inf):
            return dotted(path)
    return None


# ----------------------------------------------------------------------------- the checks


def check_declares_records(s: Subject) -> None:
    """``Inputs`` (or ``None``) and ``Outputs`` are contract records: frozen ``Record`` dataclasses."""
    why = why_not_contract_record(s.system.output_type())
    if why:
        raise s.fail("declares_records", why, "Outputs")
    it = s.system.input_type()
    if it is not None and (why := why_not_contract_record(it)):
        raise s.fail("declares_records", why, "Inputs")


def check_rate_is_valid(s: Subject) -> None:
    """``rate_hz`` is a positive finite number of Hz, or ``None`` (event-driven)."""
    try:
        check_rate(getattr(s.system, "rate_hz", "missing"))
    except ValueError as e:
        raise s.fail("rate", str(e), "rate_hz") from None


def check_initial_output(s: Subject) -> None:
    """``initial_output()`` is a frozen record of the declared type with read-only arrays (NaN
    allowed: "no value yet")."""
    _check_record(s, "initial_output", s.fresh().initial_output(), "initial_output()", finite=False)


def check_outputs(s: Subject) -> None:
    """On the clean inputs every output is a frozen record of the declared type, with read-only
    arrays and finite floats."""
    for k, out in enumerate(s.run("outputs", s.fresh(), s.clean_steps())):
        _check_record(s, "outputs", out, f"the output of step {k} (t = {s.times[k]:g} s)", finite=True)


def check_inputs_never_mutated(s: Subject) -> None:
    """No step changes its input record (nor an array or record nested in it)."""
    system = s.fresh()
    for k, (t, rec) in enumerate(s.clean_steps()):
        before = copy.deepcopy(rec)
        s.run("inputs_never_mutated", system, [(t, rec)])
        if not records_equal(rec, before):
            raise s.fail(
                "inputs_never_mutated",
                f"step {k} (t = {t:g} s) changed its input record",
                first_difference(rec, before) or None,
            )


def check_seeded_runs_identical(s: Subject) -> None:
    """Two fresh instances (the same seed) stepped over the same inputs give equal outputs."""
    a = s.run("seeded_runs_identical", s.fresh(), s.clean_steps())
    b = s.run("seeded_runs_identical", s.fresh(), s.clean_steps())
    for k, (x, y) in enumerate(zip(a, b)):
        if (where := first_difference(x, y)) is not None:
            raise s.fail(
                "seeded_runs_identical",
                f"two fresh instances differ at step {k} (t = {s.times[k]:g} s): a global generator, a clock "
                "or state shared between instances",
                where or None,
            )


def _nan_index(s: Subject) -> int:
    """The step whose input has the most float leaves (the first such, from step 1 on)."""
    counts = [len(float_paths(rec)) for rec in s.inputs]
    return max(range(1, len(counts)), key=lambda k: (counts[k], -k))


def check_on_nan(s: Subject) -> None:
    """A NaN in each float input field, in turn, gets the declared ``on_nan`` behaviour."""
    check = "on_nan"
    if s.on_nan == "none":
        for k, rec in enumerate(s.inputs):
            if paths := float_paths(rec):
                raise s.fail(check, f"declares on_nan='none' but inputs[{k}] has float fields", dotted(paths[0]))
        return
    k0 = _nan_index(s)
    paths = float_paths(s.inputs[k0])
    if not paths:
        raise s.fail(check, f"declares on_nan={s.on_nan!r} but its inputs have no float field (declare 'none')")
    steps = s.clean_steps()
    base = s.fresh()
    prefix = s.run(check, base, steps[:k0])
    last = prefix[-1] if prefix else base.initial_output()
    clean = s.run(check, clone(base), steps[k0:])
    for path in paths:
        _check_nan_field(s, clone(base), path, steps[k0:], clean, last)


def _check_nan_field(s: Subject, twin, path, steps, clean, last) -> None:
    """The declared behaviour for a NaN at ``path`` in the first of ``steps`` (``clean``: the
    outputs of the clean steps; ``last``: the output before them)."""
    check, field, name = "on_nan", dotted(path), path_name(path)
    want = nan_behaviour(s.on_nan, field)
    step = s.stepper(twin)
    t0, rec = steps[0]
    try:
        out = step(t0, with_nan(rec, path))
    except Exception as e:
        if want == "fault" and isinstance(e, TrocarError):
            return
        if want == "raise" and isinstance(e, ValueError) and name in str(e):
            return
        expected = {"raise": f"a ValidationError naming {name!r}", "fault": "a TrocarError"}.get(want, "no error")
        raise s.fail(
            check, f"declares {want!r} but a NaN raised {type(e).__name__}: {e} (expected {expected})", field
        ) from e
    if want in ("raise", "fault"):
        raise s.fail(check, f"declares {want!r} but a NaN was accepted (nothing raised)", field)
    _check_record(s, check, out, "the output of a step with a NaN input", finite=False)
    if want in ("hold", "fallback") and (where := _all_finite(out)) is not None:
        raise s.fail(check, f"declares {want!r} but the NaN reached output {where}", field)
    if want == "ignore" and (where := first_difference(out, clean[0])) is not None:
        raise s.fail(check, f"declares 'ignore' but output {where or '(type)'} differs from the clean input's", field)
    if want == "hold":
        for p, v in leaves(out):
            if isinstance(v, np.ndarray) and v.dtype.kind == "f" and not records_equal(v, held := _get_path(last, p)):
                raise s.fail(check, f"declares 'hold' but output {dotted(p)} changed ({held} -> {v})", field)
    if want == "propagate" and _has_float(out):
        if _all_finite(out) is None and records_equal(out, clean[0]):
            for (t, r), c in zip(steps[1:], clean[1:]):  # the NaN sample held, as a diagram holds it
                o = s.run(check, twin, [(t, with_nan(r, path) if path in float_paths(r) else r)])[0]
                if _all_finite(o) is not None or not records_equal(o, c):
                    return
            raise s.fail(
                check,
                "declares 'propagate' (the default) but the NaN reached no output: the outputs stay finite and equal "
                "to those of the clean input (declare 'ignore', 'hold' or 'fallback' if that is on purpose)",
                field,
            )


def _has_float(out) -> bool:
    """True if a record has a float leaf (a sink's empty output has none: nothing to propagate into)."""
    return any(isinstance(v, float) or isinstance(v, np.ndarray) and v.dtype.kind == "f" for _, v in leaves(out))


def _get_path(value, path):
    for p in path:
        value = value[p] if isinstance(p, int) else getattr(value, p)
    return value


def _stale_index(s: Subject) -> int | None:
    for k in range(1, len(s.inputs) - 2):
        if stamp_paths(s.inputs[k]):
            return k
    return None


def check_on_stale(s: Subject) -> None:
    """A stale sample (repeated, older, or ``STALE_AGE_S`` old) gets the declared ``on_stale`` behaviour."""
    check = "on_stale"
    if s.on_stale is None:
        return
    k0 = _stale_index(s)
    if k0 is None:
        raise s.fail(check, f"declares on_stale={s.on_stale!r} but no input (after the first) has a sample time")
    steps = s.clean_steps()
    rec, paths = s.inputs[k0], stamp_paths(s.inputs[k0])
    field = ", ".join(dotted(p) for p in paths)
    if s.on_stale == "hold":
        system = s.fresh()
        last = s.run(check, system, steps[: k0 + 1])[-1]
        step = s.stepper(system)
        for what, t, sample in (
            ("the same sample again", s.times[k0 + 1], rec),
            ("an older sample (out of order)", s.times[k0 + 2], with_stamps_shifted(rec, paths, -1.0)),
        ):
            try:
                out = step(t, sample)
            except Exception as e:
                raise s.fail(check, f"declares on_stale='hold' but {what} raised {type(e).__name__}: {e}", field) from e
            if (where := first_difference(out, last)) is not None:
                raise s.fail(check, f"declares on_stale='hold' but {what} changed output {where or '(type)'}", field)
        return
    system = s.fresh()
    s.run(check, system, steps[:k0])
    twin = clone(system)
    clean = s.stepper(system)(s.times[k0], rec)
    stale = with_stamps_shifted(rec, paths, -STALE_AGE_S)
    try:
        out = s.stepper(twin)(s.times[k0], stale)
    except Exception as e:
        if s.on_stale == "fault" and isinstance(e, TrocarError):
            return
        raise s.fail(
            check, f"declares on_stale={s.on_stale!r} but a stale sample raised {type(e).__name__}: {e}", field
        ) from e
    if s.on_stale == "fault":
        raise s.fail(check, f"declares on_stale='fault' but a sample {STALE_AGE_S:g} s old raised nothing", field)
    if records_equal(out, clean):
        raise s.fail(
            check,
            f"declares on_stale='fallback' but a sample {STALE_AGE_S:g} s old gives the fresh sample's output",
            field,
        )


def drive_steps(s: Subject) -> list:
    """``(t, record)`` steps: the inputs at their times, with held samples (one repeated), NaN
    samples (held 3 steps; unless it raises on them) and stale ones (if it holds or falls back
    on them) woven in between, at times between those of two inputs (so that the inputs' own
    sample times stay as fresh as they were): what reaches its state-changing branches (a
    frozen-sample detector, a hold, a fallback)."""
    nan_paths = (
        [
            p
            for p in float_paths(s.inputs[_nan_index(s)])
            if nan_behaviour(s.on_nan, dotted(p)) not in ("raise", "fault")
        ]
        if s.on_nan != "none"
        else []
    )
    dt = s.times[1] - s.times[0]
    out, j = [], 0
    for k, (t, rec) in enumerate(zip(s.times, s.inputs)):
        extra = []
        if not s.by_injection:
            if k % 6 == 2:
                extra += [rec, rec]
            if k % 6 == 3 and nan_paths:
                p = nan_paths[j % len(nan_paths)]
                j += 1
                if p in float_paths(rec):
                    extra += [with_nan(rec, p)] * 3  # a bad sample held for three steps, as a diagram holds it
            if k % 6 == 5 and s.on_stale in ("hold", "fallback") and (paths := stamp_paths(rec)):
                extra.append(with_stamps_shifted(rec, paths, -STALE_AGE_S))
        out.append((t, rec))
        out += [(t + (i + 1) * dt / (len(extra) + 1), r) for i, r in enumerate(extra)]
    return out


def _probes(s: Subject, last, t0: float, dt: float) -> list[tuple[str, list]]:
    """Short sequences at ``t0`` (the last input's time) that start in a state-sensitive branch (a
    NaN, stale or held sample first: what a held setpoint, a last sample or a repeat counter left
    over from before a reset would change), then the last sample held."""
    out = []
    if s.on_nan != "none":
        for p in float_paths(last):
            if nan_behaviour(s.on_nan, dotted(p)) not in ("raise", "fault"):
                out.append((f"a NaN in {dotted(p)} first", [with_nan(last, p), last, last]))
    if s.on_stale == "fallback" and (paths := stamp_paths(last)):  # (a hold is relative to a last sample)
        out.append(("a stale sample first", [with_stamps_shifted(last, paths, -STALE_AGE_S), last, last]))
    out.append(("the last sample held", [last, last, last, last]))
    return [(label, [(t0 + i * dt / 4, rec) for i, rec in enumerate(seq)]) for label, seq in out]


def check_reset(s: Subject) -> None:
    """After a drive through its state-changing branches that ends on held samples, ``reset()``
    gives a fresh instance: the same initial output and, over the same drive and over short
    sequences that start with a NaN, a stale or a held sample, the same outputs."""
    check = "reset"
    drive = drive_steps(s)
    dt = s.times[1] - s.times[0]
    last, t_last = s.inputs[-1], s.times[-1]
    system = s.fresh()
    held_end = [] if s.by_injection else [(t_last + (i + 1) * dt / 4, last) for i in range(2)]
    s.run(check, system, drive + held_end)
    system.reset()
    fresh = s.fresh()
    if (where := first_difference(system.initial_output(), fresh.initial_output())) is not None:
        raise s.fail(check, "after reset(), initial_output() differs from a fresh instance's", where or None)
    probes = [("the drive", drive)] + ([] if s.by_injection else _probes(s, last, t_last, dt))
    for label, seq in probes:
        again, first = s.run(check, clone(system), seq), s.run(check, clone(fresh), seq)
        for k, (x, y) in enumerate(zip(again, first)):
            if (where := first_difference(x, y)) is not None:
                raise s.fail(
                    check,
                    f"after a drive and reset(), step {k} (t = {seq[k][0]:g} s) of {label} differs from a fresh "
                    "instance's: reset() forgets some state",
                    where or None,
                )


def check_no_clock_read(s: Subject) -> None:
    """No step reads the wall clock (``time.time``, ``time.perf_counter``, ``time.monotonic``,
    their ``_ns`` forms, ``datetime.now``): time comes in as ``t``."""
    system = s.fresh()
    step = s.stepper(system)
    for k, (t, rec) in enumerate(s.clean_steps()):
        with no_clock_reads(type(system)) as reads:
            try:
                step(t, rec)
            except Exception as e:
                if not reads:
                    raise s.fail("no_clock_read", f"step {k} raised {type(e).__name__}: {e}") from e
        if reads:
            raise s.fail("no_clock_read", f"step {k} (t = {t:g} s) read the wall clock ({reads[0]})")


def check_runs_in_diagram(s: Subject) -> None:
    """In a diagram fed by a constant source (its first input), under the simulated clock for
    1 s, it steps at its declared rate (or once per source sample if event-driven) and its
    output is a frozen record of the declared type (finiteness is not asked: the held sample
    grows stale)."""
    check = "runs_in_diagram"
    system = s.fresh()
    b = DiagramBuilder()
    src_rate = 50.0 if system.rate_hz is None else system.rate_hz
    has_inputs = system.input_type() is not None
    try:
        if has_inputs:
            b.add("inputs", ConstantSource(s.inputs[0], rate_hz=src_rate))
        b.add("system", system)
        if has_inputs:
            b.connect("inputs", "system")
        d = b.build()
        SimulatedClock(d, max(src_rate, 100.0)).run(1.0)
    except Exception as e:
        raise s.fail(check, f"{type(e).__name__}: {e}") from e
    expected = 0 if system.rate_hz is None and not has_inputs else math.ceil(src_rate * 1.0 - 1e-9)
    if d.steps_of("system") != expected:
        raise s.fail(check, f"stepped {d.steps_of('system')} times in 1 s, expected {expected}", "rate_hz")
    _check_record(s, check, d.output("system"), "its output in the diagram", finite=False)


#: ``name -> check(subject)``, in the order :func:`check_leaf_system` runs them.
CHECKS = {
    "declares_records": check_declares_records,
    "rate": check_rate_is_valid,
    "initial_output": check_initial_output,
    "outputs": check_outputs,
    "inputs_never_mutated": check_inputs_never_mutated,
    "seeded_runs_identical": check_seeded_runs_identical,
    "on_nan": check_on_nan,
    "on_stale": check_on_stale,
    "reset": check_reset,
    "no_clock_read": check_no_clock_read,
    "runs_in_diagram": check_runs_in_diagram,
}
