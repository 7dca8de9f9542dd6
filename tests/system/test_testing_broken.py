"""Deliberately broken components, each caught by ``trocar.system.testing.check_leaf_system``.

Each broken component differs from a correct one (:class:`Smoother`) by one bug; the test shows the
check that catches it, and the message naming the component, the check and the field. The correct
one passes every check, so the failures come from the bugs and not from the harness.
"""

import math
import time
from dataclasses import dataclass
from time import perf_counter

import numpy as np
import pytest

from trocar.errors import ValidationError
from trocar.system import LeafSystem, Record, check_finite
from trocar.system.testing import (
    CHECKS,
    Case,
    ContractViolation,
    check_leaf_system,
    parametrize_with_checks,
)


@dataclass(frozen=True)
class Sample(Record):
    p_world: np.ndarray
    t_sample_s: float


@dataclass(frozen=True)
class Smoothed(Record):
    p_world: np.ndarray
    held: bool


class Smoother(LeafSystem):
    """First-order filter of a position; a non-finite sample is skipped (the estimate is held), and once
    three samples have been skipped the track is lost: the estimate falls back to the origin until
    reset() (a correct component)."""

    Inputs = Sample
    Outputs = Smoothed
    on_nan = "fallback"
    rate_hz = 100.0

    def __init__(self, gain: float = 0.5):
        self.gain = gain
        self.reset()

    def reset(self) -> None:
        self._p = np.zeros(3)
        self._skipped = 0

    def initial_output(self) -> Smoothed:
        return Smoothed(np.zeros(3), False)

    def _valid(self, inputs: Sample) -> bool:
        return bool(np.all(np.isfinite(inputs.p_world)) and math.isfinite(inputs.t_sample_s))

    def step(self, t: float, inputs: Sample) -> Smoothed:
        if not self._valid(inputs):
            self._skipped += 1
            return Smoothed(self._p.copy(), True)
        if self._skipped >= 3:  # lost: fall back to the origin
            return Smoothed(np.zeros(3), True)
        self._p = self._p + self.gain * (inputs.p_world - self._p)
        return Smoothed(self._p.copy(), False)


def samples(n: int = 12) -> list[Sample]:
    return [Sample(np.array([0.01 * k, -0.002 * k, 0.05]), k / 100) for k in range(n)]


# ----------------------------------------------------------------------------- the broken ones


class ForgetfulReset(Smoother):
    """reset() forgets the skipped-sample counter: harmless on clean inputs (it stays 0), wrong once the
    skip branch has run (the reset component is still lost, or lost sooner)."""

    def reset(self) -> None:
        self._p = np.zeros(3)
        if not hasattr(self, "_skipped"):
            self._skipped = 0


class IgnoresTheStamp(Smoother):
    """Declares nothing (on_nan 'propagate', the default) but never reads t_sample_s: a NaN stamp is lost."""

    on_nan = "propagate"

    def _valid(self, inputs: Sample) -> bool:
        return bool(np.all(np.isfinite(inputs.p_world)))


class NanStampSlipsThrough(LeafSystem):
    """Declares on_nan='raise' but checks only the array: a NaN sample time passes."""

    Inputs = Sample
    Outputs = Smoothed
    on_nan = "raise"
    rate_hz = 100.0

    def reset(self) -> None:
        pass

    def initial_output(self) -> Smoothed:
        return Smoothed(np.zeros(3), False)

    def step(self, t: float, inputs: Sample) -> Smoothed:
        check_finite(inputs, "p_world")  # forgets t_sample_s
        return Smoothed(inputs.p_world, False)


class WrongOutputType(Smoother):
    """Returns its input record instead of its declared Outputs."""

    def step(self, t: float, inputs: Sample):
        super().step(t, inputs)
        return inputs


class ReadsTheClock(Smoother):
    """Measures its own step time with the wall clock (time comes in as t)."""

    def step(self, t: float, inputs: Sample) -> Smoothed:
        t0 = perf_counter()
        out = super().step(t, inputs)
        self.last_step_s = perf_counter() - t0
        return out


class ReadsTimeTime(Smoother):
    """Stamps its output with time.time() and swallows the error (the read is still seen)."""

    def step(self, t: float, inputs: Sample) -> Smoothed:
        try:
            self.stamp = time.time()
        except Exception:
            self.stamp = None
        return super().step(t, inputs)


@dataclass(frozen=True)
class Tagged(Record):
    p_world: np.ndarray
    tags: dict


class MutatesItsInput(LeafSystem):
    """Writes into its input record's dict (the producer's state)."""

    Inputs = Tagged
    Outputs = Smoothed
    rate_hz = 100.0

    def reset(self) -> None:
        pass

    def initial_output(self) -> Smoothed:
        return Smoothed(np.zeros(3), False)

    def step(self, t: float, inputs: Tagged) -> Smoothed:
        inputs.tags["seen_at_s"] = t
        return Smoothed(inputs.p_world, False)


@dataclass(frozen=True)
class LeakyOutputs(Record):
    p_world: np.ndarray
    held: bool

    def __post_init__(self):  # forgets super().__post_init__(): the array stays writeable
        pass


class WriteableOutputArray(Smoother):
    """Its output record's __post_init__ does not call Record's, so the array it returns is writeable."""

    Outputs = LeakyOutputs

    def initial_output(self) -> LeakyOutputs:
        return LeakyOutputs(np.zeros(3), False)

    def step(self, t: float, inputs: Sample) -> LeakyOutputs:
        out = super().step(t, inputs)
        return LeakyOutputs(out.p_world.copy(), out.held)


@dataclass
class PlainInputs:
    p_world: np.ndarray


class PlainDataclassPorts(Smoother):
    """Inputs a plain dataclass, not a frozen Record."""

    Inputs = PlainInputs


# ----------------------------------------------------------------------------- tests


def test_the_correct_component_passes_every_check():
    check_leaf_system(Smoother(), inputs=samples())


def test_a_users_component_is_checked_in_three_lines():
    from trocar.system.testing import check_leaf_system

    check_leaf_system(Smoother(gain=0.5), inputs=[Sample(np.array([k, 0.0, 0.0]), k / 100) for k in range(10)])


def test_a_reset_that_forgets_is_caught_after_the_fallback_branch():
    # On clean inputs only, reset() looks right: the forgotten counter is zero there.
    a, b = ForgetfulReset(), ForgetfulReset()
    clean = [(k / 100, s) for k, s in enumerate(samples())]
    [a.step(t, s) for t, s in clean]
    a.reset()
    assert all(np.array_equal(a.step(t, s).p_world, b.step(t, s).p_world) for t, s in clean)
    # The check drives it through NaN samples first (the skip and fallback branches), then compares.
    with pytest.raises(ContractViolation, match=r"ForgetfulReset fails check 'reset'.*reset\(\) forgets") as e:
        check_leaf_system(ForgetfulReset(), inputs=samples())
    assert e.value.check == "reset" and e.value.field in ("p_world", "held")


def test_a_nan_sample_time_that_slips_through_is_caught():
    with pytest.raises(
        ContractViolation, match=r"NanStampSlipsThrough fails check 'on_nan', field t_sample_s: declares 'raise'"
    ) as e:
        check_leaf_system(NanStampSlipsThrough(), inputs=samples())
    assert e.value.field == "t_sample_s"


def test_an_output_of_the_wrong_type_is_caught():
    with pytest.raises(
        ContractViolation, match=r"WrongOutputType fails check 'outputs'.*is a Sample, the declared Outputs is Smoothed"
    ):
        check_leaf_system(WrongOutputType(), inputs=samples())


@pytest.mark.parametrize("cls, clock", [(ReadsTheClock, "time.perf_counter"), (ReadsTimeTime, "time.time")])
def test_a_clock_read_inside_step_is_caught(cls, clock):
    with pytest.raises(ContractViolation, match=rf"{cls.__name__} fails check 'no_clock_read'.*\({clock}\)"):
        check_leaf_system(cls(), inputs=samples(), checks=["no_clock_read"])
    assert time.time() > 0 and perf_counter() > 0  # the clocks are back after the check


def test_a_mutated_input_is_caught():
    inputs = [Tagged(np.array([0.01 * k, 0.0, 0.0]), {}) for k in range(8)]
    with pytest.raises(ContractViolation, match=r"MutatesItsInput fails check 'inputs_never_mutated', field tags"):
        check_leaf_system(MutatesItsInput(), inputs=inputs, checks=["inputs_never_mutated"])


def test_a_writeable_output_array_is_caught():
    with pytest.raises(
        ContractViolation, match=r"WriteableOutputArray fails check 'initial_output', field p_world: .*writeable"
    ):
        check_leaf_system(WriteableOutputArray(), inputs=samples())
    with pytest.raises(ContractViolation, match=r"fails check 'outputs', field p_world: .*writeable"):
        check_leaf_system(WriteableOutputArray(), inputs=samples(), checks=["outputs"])


def test_plain_dataclass_ports_are_caught():
    with pytest.raises(
        ContractViolation, match=r"fails check 'declares_records', field Inputs: PlainInputs does not subclass"
    ):
        check_leaf_system(PlainDataclassPorts(), inputs=[PlainInputs(np.zeros(3))] * 4)


def test_a_bad_declaration_is_refused_when_the_class_is_created():
    with pytest.raises(ValidationError, match=r"Bad\.on_nan one of 'propagate', .* got 'explode'"):

        class Bad(Smoother):
            on_nan = "explode"

    with pytest.raises(ValidationError, match=r"Bad\.on_stale one of None, 'hold', 'fallback', 'fault', got 'late'"):

        class Bad(Smoother):  # noqa: F811
            on_stale = "late"

    with pytest.raises(ValidationError, match=r"on_nan\['p_world'\] one of"):

        class Bad(Smoother):  # noqa: F811
            on_nan = {"*": "raise", "p_world": "none"}


def test_a_wrong_declaration_is_caught():
    class ClaimsToRaise(Smoother):
        on_nan = "raise"  # it falls back

    with pytest.raises(
        ContractViolation,
        match=r"ClaimsToRaise fails check 'on_nan', field p_world: declares 'raise' but a NaN was accepted",
    ):
        check_leaf_system(ClaimsToRaise(), inputs=samples(), checks=["on_nan"])
    with pytest.raises(ContractViolation, match=r"declares 'propagate' \(the default\) but the NaN reached no output"):
        check_leaf_system(IgnoresTheStamp(), inputs=samples(), checks=["on_nan"])


def test_a_factory_gives_the_fresh_instances_and_bad_arguments_are_refused():
    check_leaf_system(
        None, inputs=lambda times: [Sample(np.array([t, 0.0, 0.0]), t) for t in times], make=lambda rng: Smoother()
    )
    with pytest.raises(ValidationError, match="Expected inputs"):
        check_leaf_system(Smoother())
    with pytest.raises(ValidationError, match="Expected check names"):
        check_leaf_system(Smoother(), samples(), checks=["nope"])
    with pytest.raises(ValidationError, match=r"Expected inputs\[2\] for Smoother a Sample, got Tagged"):
        check_leaf_system(Smoother(), [*samples(2), Tagged(np.zeros(3), {}), *samples(2)])


@parametrize_with_checks([Case(lambda rng: Smoother(), samples(), "Smoother")])
def test_parametrize_with_checks_gives_one_case_per_check(system, check):
    check(system)


def test_parametrize_with_checks_ids():
    mark = parametrize_with_checks([Case(lambda rng: Smoother(), samples(), "Smoother")])
    assert [p.id for p in mark.args[1]] == [f"Smoother-{c}" for c in CHECKS]


def test_a_tip_controller_whose_reset_forgets_its_samples_is_caught(monkeypatch):
    """The issue's example: the tracked-tip controller's reset() that keeps its last tip sample and its
    repeat counter (and so meets a held sample after reset as a frozen tip) fails the reset check."""
    from tests.conformance import registry as R

    from trocar.control import TipController

    for cls, attrs in R.proposed_classes().items():
        for attr, value in attrs.items():
            monkeypatch.setattr(cls, attr, value)
    entry = next(e for e in R.REGISTRY if e.name == "TipController(flex_track)")
    check_leaf_system(entry.case(), checks=["reset"])  # the real reset() passes

    def forgetful_reset(self):
        self._last_setpoint = None
        if not hasattr(self, "_last_tip"):
            self._last_tip, self._same_tip = None, 0

    monkeypatch.setattr(TipController, "reset", forgetful_reset)
    with pytest.raises(ContractViolation, match=r"TipController\(flex_track\) fails check 'reset'.*reset\(\) forgets"):
        check_leaf_system(entry.case(), checks=["reset"])
