"""The paper's searches against oracles whose answer is known."""

import math

from natosc_ros.core.paper.search import PaperGravitySearch, PaperInertiaSearch, Trial
import pytest


def gravity_oracle(truth):
    """Make an arm whose gravity factor is `truth`: falls below, omega^2 ~ f - truth above."""
    def measure(factor):
        fell = factor < truth - 1e-12
        return Trial(factor, fell, math.nan if fell else math.sqrt(max(factor - truth, 0.0)))
    return measure


def run(search, measure):
    while (factor := search.propose()) is not None:
        search.tell(measure(factor))
    return search


@pytest.mark.parametrize('truth, best, fell_at', [
    (1.0, 1.0, 0.999), (1.0047, 1.005, 1.004), (0.97, 0.97, 0.969)])
def test_gravity_search_stops_at_the_last_factor_before_the_fall(truth, best, fell_at):
    """Coarse then fine steps bracket the true factor to one fine step."""
    search = run(PaperGravitySearch(start=1.10, coarse=0.01, fine=0.001),
                 gravity_oracle(truth))
    assert search.result() == (pytest.approx(best), pytest.approx(fell_at))


def test_gravity_search_takes_the_papers_number_of_steps():
    """From 1.10 in steps of 0.01 to a truth of 1.000: 11 coarse, then one fine (a fall)."""
    search = run(PaperGravitySearch(start=1.10), gravity_oracle(1.0))
    assert [t.factor for t in search.trials][-3:] == [1.0, 0.99, 0.999]
    assert len(search.trials) == 13


def test_gravity_search_reports_no_best_when_everything_falls():
    """An arm that falls at every factor gives no best factor."""
    search = run(PaperGravitySearch(start=1.02, lowest=0.9), gravity_oracle(1.5))
    assert search.result()[0] is None


@pytest.mark.parametrize('truth', [1.0, 1.03, 0.962])
def test_inertia_search_interpolates_omega_squared_equals_kp(truth):
    """omega^2 = (f / truth) kp: the interpolated factor is the truth."""
    kp = 1.25
    search = run(PaperInertiaSearch(kp=kp, start=1.10, step=0.05),
                 lambda f: Trial(f, False, math.sqrt(f / truth * kp)))
    assert search.result() == pytest.approx(truth, rel=1e-9)


def test_inertia_search_stops_when_the_answer_is_out_of_range():
    """omega^2 / kp of 2.2 at 1.05 (a gravity error): stop after one trial, say why."""
    search = run(PaperInertiaSearch(kp=1.25, start=1.05, step=0.01),
                 lambda f: Trial(f, False, math.sqrt(2.2 * 1.25 * f / 1.05)))
    assert len(search.trials) == 1 and search.result() is None
    assert 'identify gravity first' in search.reason


def test_gravity_search_goes_on_past_a_noisy_rise_in_omega():
    """A measured omega that rises on the way down does not end the gravity search."""
    def measure(factor):
        noisy = 1.3 if abs(factor - 1.04) < 1e-9 else math.sqrt(max(factor - 1.0, 0.0))
        return Trial(factor, factor < 1.0, noisy)
    search = run(PaperGravitySearch(start=1.05), measure)
    assert search.result() == (pytest.approx(1.0), pytest.approx(0.999))


def test_inertia_search_without_a_bracket_gives_none():
    """When omega^2 stays above kp down to the lowest factor, there is no answer."""
    search = run(PaperInertiaSearch(kp=1.0, start=1.1, step=0.1, lowest=0.8),
                 lambda f: Trial(f, False, 2.0))
    assert search.result() is None
