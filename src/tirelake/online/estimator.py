"""The streaming estimator: chunks of raw samples in, one force estimate per revolution out.

``StreamingEstimator.feed(ax, ay, az, encoder, index)`` takes any number of samples (one, a DAQ
block, a whole recording) and returns the revolutions whose window — plus the look-ahead its
filter needs — is complete; ``finish()`` returns the rest when the stream ends.

Why the output does not depend on where the chunks end: every sample is stored by its absolute
number and every step happens at a definite sample of the stream. A step is an *event* with the
sample at which its data are complete — an index pulse once its line fit's span has arrived, a
passage's early step once its encoder line has, the passage once its segment has, a warm-up once
the wheel has turned ``warmup_revs`` times — and events run in the order of those samples,
whatever the chunking. The next passage is only looked
for after the previous one ran, so the state it sees (segment plan, rolling medians, revolution
boundaries) is always the same.

The method is the batch pipeline's (``features.extract``), one passage at a time
(``online.passage``), in two steps so that the sample completing a window costs little: the
encoder line and most of the segment filter's product run while the filter's look-ahead is still
arriving (``begin_passage``), the rest when it has (``measure_passage``). What the batch pipeline
takes from the whole run comes from the stream's past: the patch phase from a synchronous average
over the first turns (``features.patch.patch_phase`` on the warm-up), the index count from the
pulses so far (``online.revolutions``), the yardsticks of the weak-extreme and off-centre checks
from rolling medians.

Bad input never raises: NaN samples, a saturated stretch, a slip-ring dropout flag the revolutions
whose window they reach; a missing index pulse is inferred from the counts (numbering does not
shift) and flagged; counts that jump or stop make their line fit a glitch (flagged) and a frozen
encoder makes no passage at all; passages with no patch in a row re-run the phase search (an
encoder that lost counts). Arrays of different lengths are a programming error (``ValueError``)
and leave the stream as it was.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from tirelake.features.calibration import SensorCalibration, estimate_calibration
from tirelake.features.extract import Patches
from tirelake.features.patch import RUN_DOUBTFUL, PatchPhase, doubt_names, patch_phase, problem_names
from tirelake.features.quality import sample_quality
from tirelake.features.revolutions import ENCODER_GLITCH, SPEED_JUMP, irregular_names
from tirelake.lake.schemas import Q_DROPOUT, Q_NAN, Q_SATURATED, Q_SPIKE
from tirelake.online.buffer import AXES_BLOCK, FILTERED_BLOCK, SampleBuffer
from tirelake.online.config import StreamConfig
from tirelake.online.estimate import RevolutionEstimate
from tirelake.online.passage import (
    SPEED_MARGIN,
    CausalLowpass,
    OnlinePlan,
    Passage,
    PassageStart,
    RunningTypicals,
    begin_passage,
    measure_passage,
    plan_for,
)
from tirelake.online.revolutions import IndexTracker
from tirelake.online.suspects import SuspectSamples
from tirelake.online.trust import ForceTrust

_PULSE, _BEGIN, _PASSAGE = 0, 1, 2  # event kinds; at the same sample pulses run first
_REPLAN_SLOWER = 0.985  # a passage this much slower than the plan's speed (it allows 3 %) re-sizes the next
_REPLAN_FASTER = 1.25  # … and one this much faster, to give the look-ahead back


@dataclass(frozen=True)
class Calibration:
    """A mount's calibration: where the patch lies against the encoder, and the speed of the plan.

    With the batch pipeline's calibration of a run, the stream measures that run exactly as the
    batch pipeline does (the test of ``tests/online/test_batch.py``); a vehicle would calibrate
    its mount once and pass it to every stream.
    """

    phase: PatchPhase
    rate: float | None = None  # counts per sample the segments are sized for (None: the warm-up's)
    sensor: SensorCalibration | None = None  # the axes' correction (None: the stream's own, or none)

    @classmethod
    def from_patches(cls, patches: Patches, counts_per_rev: int) -> Calibration:
        """The phase and segment plan ``features.extract.locate_patches`` found for a run."""
        if patches.phase is None:
            raise ValueError("these patches carry no phase")
        rate = None
        if patches.plan is not None:
            rate = counts_per_rev / 360.0 / (SPEED_MARGIN * patches.plan.samples_per_deg)
        return cls(patches.phase, rate, patches.calibration if patches.corrected else None)


@dataclass
class StreamStats:
    """What happened to the stream so far (for logs, the CLI's summary and the tests)."""

    samples: int = 0
    chunks: int = 0
    pulses: int = 0
    passages: int = 0
    estimates: int = 0
    usable: int = 0
    calibrations: int = 0
    failed_calibrations: int = 0
    replans: int = 0
    skipped_passages: int = 0  # passages whose window reached before the stream's start
    notes: list[str] = field(default_factory=list)


Predictor = Callable[[int, np.ndarray, bool], dict[str, float]]


class StreamingEstimator:
    """Online Fx, Fy, Fz per revolution from the raw stream of one tire (see the module docstring).

    ``predict(revolution, windows, usable)`` returns the forces of one revolution from its (3,
    n_points) windows (``online.models.ForceModels.predictor()``); None estimates nothing (the
    windows and flags alone, e.g. to build a training table). When what it returns has a
    ``trust`` (an ``online.trust.Prediction``), each estimate carries it: the forces' intervals
    (NaN where a force is not given) and domain checks.

    ``calibration``: the patch's phase against the encoder (and the speed to size segments for)
    if already known — the sensor is glued once, so a previous run of the same mount, or the batch
    pipeline's ``Patches`` of a run (``Calibration.from_patches``). Without it the stream finds the
    phase itself over its first ``warmup_revs`` turns.
    """

    def __init__(
        self,
        config: StreamConfig,
        predict: Predictor | None = None,
        calibration: Calibration | None = None,
        sensor: SensorCalibration | None = None,
    ):
        self.config = config
        self.predict = predict
        self._given = calibration if calibration is not None and calibration.phase.found else None
        # the installation's sensor calibration, if known (else the calibration's, else the warm-up's)
        self._given_sensor = sensor or (calibration.sensor if calibration is not None else None)
        self.stats = StreamStats()
        causal = config.filter == "causal"
        self._history = int(config.warmup_revs * config.max_revolution_s * config.sample_rate_hz) + 1
        # room for what ``_trim`` keeps (two histories) from the start: no growth copy mid-stream
        self._buf = SampleBuffer(capacity=2 * self._history + 4096, causal=causal)
        self._causal = CausalLowpass(config) if causal else None
        self._tracker = IndexTracker(config.counts_per_rev, config.features.index_tolerance_counts)
        self._suspects = SuspectSamples(config.range_g)
        self._typicals = RunningTypicals.empty(config.stats_window, config.features.speed_neighbours)
        self._sign = 0  # +1 / −1 once the direction of the counts is known
        self._rate = math.nan  # counts per sample at the warm-up
        self._pulse_half = 16
        self._prev_index = 0
        self._pulse_cursor = 0  # next sample to look for index pulses in
        self._events: list[tuple[int, int, int, object]] = []
        self._seq = 0
        self._warmup_from = 0  # first sample of the current warm-up window
        self._phase: PatchPhase | None = None
        self._plan: OnlinePlan | None = None
        self._target = math.nan  # counts of the next passage's patch centre
        self._scan = 0  # next sample to look for the next passage's crossing in
        self._waiting = False  # a passage event is queued: the next one is not looked for yet
        self._begun: PassageStart | None = None  # the queued passage's early step, once run
        self._measured: Passage | None = None  # the passage just estimated, not yet learnt from
        self._failures = 0  # passages in a row without a patch
        self._trigger_start, self._trigger_scan = -1, 0
        self._ended = False
        self._sensor: SensorCalibration | None = None  # once known, every sample is corrected with it

    # ------------------------------------------------------------------------ public API
    def feed(
        self, ax: np.ndarray, ay: np.ndarray, az: np.ndarray, encoder: np.ndarray, index: np.ndarray
    ) -> list[RevolutionEstimate]:
        """Append one chunk (any length) and return the estimates it completed, in stream order."""
        first = self._buf.end
        if self._causal is None and _plain(ax, ay, az, encoder, index):  # the DAQ's arrays
            if self._ended:
                raise ValueError("the stream has ended (finish() was called): start a new estimator")
            n = encoder.shape[0]
            if n == 0:
                return []
            self._buf.append_raw(ax, ay, az, encoder, index, negate=self._sign < 0)
            axes = self._buf.view(AXES_BLOCK, first, first + n)
        else:
            chunk = _check_chunk(ax, ay, az, encoder, index)
            if self._ended:
                raise ValueError("the stream has ended (finish() was called): start a new estimator")
            n = chunk["encoder"].shape[0]
            if n == 0:
                return []
            if self._sign < 0:
                chunk["encoder"] = -chunk["encoder"]
            if self._causal is not None:
                chunk[FILTERED_BLOCK] = self._causal(chunk[AXES_BLOCK])
            self._buf.append(chunk)
            axes = chunk[AXES_BLOCK]
        self.stats.chunks += 1
        self.stats.samples += n
        self._suspects.scan(axes, first)
        out: list[RevolutionEstimate] = []
        self._advance(out)
        self._trim()
        return out

    def finish(self) -> list[RevolutionEstimate]:
        """The stream has ended: measure the passages still waiting for look-ahead (flagged incomplete)."""
        out: list[RevolutionEstimate] = []
        if self._ended:
            return out
        self._ended = True
        self._advance(out, final=True)
        return out

    @property
    def phase(self) -> PatchPhase | None:
        return self._phase

    @property
    def plan(self) -> OnlinePlan | None:
        return self._plan

    @property
    def samples_seen(self) -> int:
        return self._buf.end

    @property
    def early_step(self) -> PassageStart | None:
        """The queued passage's early step once it has run (None before): a new object each passage.

        Read-only, for timing it (benchmarks/bench_online.py tells the feed call that ran it).
        """
        return self._begun

    # ------------------------------------------------------------------------ the timeline
    def _advance(self, out: list[RevolutionEstimate], final: bool = False) -> None:
        end = self._buf.end
        while True:
            if self._measured is not None:  # the last passage's bookkeeping, deferred past its estimate
                passage, self._measured = self._measured, None
                self._learn(passage)
            if not self._sign and not self._calibrate_encoder():
                return
            self._discover_pulses()
            if self._phase is None:
                warmed = self._warmup_trigger()
                top = self._events[0][0] if self._events else math.inf
                if warmed is not None and warmed + 1 < top:  # ties: the pulses of that sample first
                    self._calibrate_phase(warmed)
                    continue
                if not self._events or top > end:
                    if final:
                        self._drain(out, final=True)
                    return
                self._run_next(out)
                continue
            if not self._waiting:
                self._discover_passage(final)
            if not self._events:
                return
            top = self._events[0][0]
            if top > end and not final:
                return
            emitted = len(out)
            self._run_next(out, final=final and top > end)
            if len(out) > emitted and top == end and not final:
                # The estimate was completed by the last sample held: nothing else can be ready in
                # this chunk (its pulses ran first, the next passage is a turn away), so the
                # bookkeeping (yardsticks, re-planning, the next passage's search) waits for the
                # next call, and the estimate goes out now. The order of steps is unchanged.
                return

    def _run_next(self, out: list[RevolutionEstimate], final: bool = False) -> None:
        ready, kind, _, payload = heapq.heappop(self._events)
        if kind == _PULSE:
            self._run_pulse(int(payload))  # type: ignore[arg-type]
        elif kind == _BEGIN:
            assert self._plan is not None
            if int(payload[0]) < self._plan.reach_window:  # type: ignore[index]
                return  # the passage will be skipped: its window may reach before the stream
            self._begun = begin_passage(
                self._buf,
                int(payload[0]),  # type: ignore[index]
                self._plan,
                self.config,
                stream_end=self._buf.end if final else None,
                suspects=self._suspects,
            )
        else:
            self._waiting = False
            centre, target = payload  # type: ignore[misc]
            estimate = self._run_passage(int(centre), float(target), ready, final)
            if estimate is not None:
                out.append(estimate)

    def _drain(self, out: list[RevolutionEstimate], final: bool) -> None:
        while self._events:
            self._run_next(out, final)

    def _push(self, ready: int, kind: int, payload: object) -> None:
        heapq.heappush(self._events, (ready, kind, self._seq, payload))
        self._seq += 1

    # ------------------------------------------------------------------------ warm-up
    def _warmup_trigger(self) -> int | None:
        """The sample at which the wheel has turned ``warmup_revs`` times since ``_warmup_from``.

        The search resumes where the last call stopped (one-sample chunks stay cheap). A window in
        which the wheel does not turn that far within the history slides on by half the history,
        at fixed samples, so the buffer stays bounded and the outcome does not depend on chunking.
        """
        goal = self.config.warmup_revs * self.config.counts_per_rev
        while True:
            start = self._warmup_from
            if self._trigger_start != start:
                self._trigger_start, self._trigger_scan = start, start
            limit = min(self._buf.end, start + self._history)
            if self._trigger_scan < limit:
                reference = self._buf.get("encoder", start)
                moved = np.abs(self._buf.view("encoder", self._trigger_scan, limit) - reference) >= goal
                hit = int(np.argmax(moved))
                if moved[hit]:
                    return self._trigger_scan + hit
                self._trigger_scan = limit
            if self._buf.end < start + self._history:
                return None
            self._warmup_from = start + self._history // 2

    def _calibrate_encoder(self) -> bool:
        """Direction and speed of the counts, once the wheel has turned ``warmup_revs`` times."""
        reached = self._warmup_trigger()
        if reached is None:
            return False
        start = self._warmup_from
        moved = int(self._buf.get("encoder", reached)) - int(self._buf.get("encoder", start))
        self._sign = 1 if moved > 0 else -1
        if self._sign < 0:  # the rig counts down: count the other way, as the batch pipeline does
            live = self._buf.view("encoder", self._buf.base, self._buf.end)
            live *= -1
        self._rate = abs(moved) / max(reached - start, 1)
        cpr = self.config.counts_per_rev
        self._pulse_half = max(16, math.ceil(5.0 * cpr / 360.0 / self._rate))
        self._pulse_cursor = self._buf.base
        return True

    def _calibrate_phase(self, reached: int) -> None:
        """The patch phase from a synchronous average over the warm-up turns (batch: ``patch_phase``).

        The first time, the sensor's installation too (batch: ``features.calibration``): the mount's
        given one, or the warm-up's own; from then on the phase and every passage are measured in
        the liner's frame, as the batch pipeline reads the run the models were trained on.
        """
        start = self._warmup_from
        phase, rate = self._phase_over(start, reached)
        found = self._sensor is None and phase is not None and phase.found
        if found and self._calibrate_sensor(phase, rate, start, reached):  # type: ignore[arg-type]
            phase, rate = self._phase_over(start, reached)
        if self._given is not None and phase is not None:  # the mount's earlier calibration
            phase = self._given.phase
            rate = self._given.rate or rate
        self._warmup_from = reached
        if phase is None or not phase.found:
            self.stats.failed_calibrations += 1
            reason = phase.reason if phase is not None else "the wheel turned too slowly"
            self.stats.notes.append(f"samples {start}-{reached}: no patch phase ({reason})")
            return
        self.stats.calibrations += 1
        self._adopt(phase, rate, start)

    def _calibrate_sensor(self, phase: PatchPhase, rate: float, start: int, stop: int) -> bool:
        """Adopt the given or the warm-up's sensor calibration; True if there is one."""
        cfg = self.config
        sensor = self._given_sensor
        if sensor is None and cfg.features.self_calibrate:
            lo = max(start, self._buf.base)
            axes = self._buf.view(AXES_BLOCK, lo, stop)
            enc = self._buf.view("encoder", lo, stop)
            quality = sample_quality(axes[0], axes[1], axes[2], cfg.range_g)
            omega = np.full(enc.shape[0], rate * cfg.sample_rate_hz * 2.0 * math.pi / cfg.counts_per_rev)
            found = estimate_calibration(
                axes[0], axes[1], axes[2], enc, cfg.counts_per_rev, phase.centre_counts, omega,
                cfg.liner_radius_m, quality != 0, phase.polarity, cfg.features.calibration(),
            )  # fmt: skip
            if found.trusted:
                sensor = found
            else:
                self.stats.notes.append(f"samples {lo}-{stop}: axes left uncorrected ({found.problem})")
        if sensor is None:
            return False
        self._sensor = sensor  # the buffer keeps what the sensor read; what is measured is corrected
        return True

    def _phase_over(self, start: int, stop: int) -> tuple[PatchPhase | None, float]:
        """The patch phase over samples ``start … stop − 1``, and the speed to size segments for.

        The speed is that of the slowest whole turn in the span: the batch pipeline sizes its
        segments for the run's slowest revolutions (2nd percentile), the stream for its past ones.
        """
        start = max(start, self._buf.base)
        enc = self._buf.view("encoder", start, stop)
        rate = (float(enc[-1]) - float(enc[0])) / max(stop - start - 1, 1)
        if not rate >= self.config.min_rate:
            return None, rate
        rate = _slowest_turn(enc, self.config.counts_per_rev, rate)
        axes = self._buf.view(AXES_BLOCK, start, stop)
        quality = sample_quality(axes[0], axes[1], axes[2], self.config.range_g)
        if self._sensor is not None:
            axes = self._sensor.correct_block(axes)
        cfg = self.config
        phase = patch_phase(
            axes[0], axes[2], enc, cfg.counts_per_rev, rate, cfg.range_g, cfg.features, quality,
            cfg.sample_rate_hz, cfg.liner_radius_m,
        )  # fmt: skip
        return phase, rate

    def _adopt(self, phase: PatchPhase, rate: float, scan_from: int) -> None:
        """Use ``phase`` from ``scan_from`` on: the next passage is its first crossing after it."""
        self._phase = phase
        if self._plan is None or not self._plan_fits(rate):
            self._plan = plan_for(rate, self.config)
        cpr = self.config.counts_per_rev
        counts = float(self._buf.get("encoder", max(scan_from, self._buf.base)))
        m = math.ceil((counts - phase.centre_counts) / cpr)
        self._target = phase.centre_counts + cpr * m
        self._scan = scan_from
        self._waiting = False

    def _plan_fits(self, rate: float) -> bool:
        assert self._plan is not None
        return self._plan.rate * _REPLAN_SLOWER <= rate <= self._plan.rate * _REPLAN_FASTER

    # ------------------------------------------------------------------------ discovery
    def _discover_pulses(self) -> None:
        start, end = self._pulse_cursor, self._buf.end
        if start >= end:
            return
        self._pulse_cursor = end
        if end - start == 1:  # one sample: no array work
            value = int(self._buf.get("index", start))
            if value and not self._prev_index:
                self._push(start + self._pulse_half + 1, _PULSE, start)
            self._prev_index = value
            return
        index = self._buf.view("index", start, end)
        if not index.any():  # the usual chunk: no pulse in it
            self._prev_index = 0
            return
        high = index.view(np.bool_)
        previous = np.concatenate([[self._prev_index != 0], high[:-1]])
        for local in np.flatnonzero(high & ~previous):
            pulse = start + int(local)
            self._push(pulse + self._pulse_half + 1, _PULSE, pulse)
        self._prev_index = int(index[-1])

    def _discover_passage(self, final: bool) -> None:
        """Find where the counts next reach the patch centre's count; queue it for when its segment is in."""
        assert self._plan is not None
        start, end = self._scan, self._buf.end
        if start >= end:
            return
        goal = math.ceil(self._target)
        if end - start == 1:  # one sample: no array work
            if self._buf.get("encoder", start) < goal:
                self._scan = end
                return
            centre = start
        else:
            counts = self._buf.view("encoder", start, end)
            if counts.max() < goal:  # the usual case after a passage: the next is a turn away
                self._scan = end
                return
            centre = start + int(np.argmax(counts >= goal))
        payload = (centre, self._target)
        self._push(centre + min(self._plan.early, self._plan.right), _BEGIN, payload)
        self._push(centre + self._plan.right, _PASSAGE, payload)
        self._waiting = True
        self._target += self.config.counts_per_rev
        self._scan = centre + 1

    # ------------------------------------------------------------------------ events
    def _run_pulse(self, pulse: int) -> None:
        self.stats.pulses += 1
        lo = max(0, pulse - self._pulse_half)
        hi = min(self._buf.end, pulse + self._pulse_half + 1)
        half = min(self._pulse_half, pulse - lo, hi - 1 - pulse)  # narrower at the stream's ends
        if half < 4:
            return
        encoder = self._buf.view("encoder", pulse - half, pulse + half + 1)
        self._tracker.add_pulse(encoder, half, pulse, half, self._rate)

    def _run_passage(self, centre: int, target: float, ready: int, final: bool) -> RevolutionEstimate | None:
        assert self._plan is not None and self._phase is not None
        plan = self._plan
        begun, self._begun = self._begun, None
        self.stats.passages += 1
        if centre - plan.reach_window < 0:  # its window may reach before the stream started
            self.stats.skipped_passages += 1
            return None
        if final and centre + plan.reach_window > self._buf.end - 1:
            self.stats.skipped_passages += 1
            return None
        passage = measure_passage(
            self._buf,
            centre,
            target,
            self._phase,
            plan,
            self.config,
            self._tracker,
            self._typicals,
            stream_end=self._buf.end if final else None,
            suspects=self._suspects,
            begun=begun,
            sensor=self._sensor,
        )
        estimate = self._estimate(passage, min(ready, self._buf.end))
        self._measured = passage  # learnt from before anything else happens (``_advance``)
        return estimate

    def _learn(self, passage: Passage) -> None:
        """Update the rolling yardsticks, re-size the segments, re-run the phase search if lost.

        Only found, glitch-free passages tell the speed: a line through frozen or jumping counts
        would re-size the segments for a speed the wheel never had.
        """
        typ = self._typicals
        typ.height_b.add(passage.height_b)
        typ.height_d.add(passage.height_d)
        typ.offset_deg.add(passage.offset_deg)
        typ.witnesses.add(passage.found, passage.disagree)
        if passage.found:
            self._failures = 0
            if not passage.irregular & ENCODER_GLITCH:
                typ.rate.add(passage.rate)
                rate = typ.rate.median()
                if rate is not None and rate >= self.config.min_rate and not self._plan_fits(rate):
                    self._plan = plan_for(rate, self.config)
                    self.stats.replans += 1
        else:
            self._failures += 1
        if self._failures >= self.config.recalibrate_after:
            self._failures = 0
            self._recalibrate(passage.centre)

    def _recalibrate(self, centre: int) -> None:
        """Passages in a row without a patch: look for the phase again over the last warm-up turns."""
        assert self._plan is not None
        stop = centre + self._plan.right
        span = min(
            self._history - 1,
            math.ceil(self.config.warmup_revs * self.config.counts_per_rev / max(self._plan.rate, 1e-9)),
        )
        phase, _ = self._phase_over(max(0, stop - span), stop)
        if phase is None or not phase.found:
            self.stats.failed_calibrations += 1
            return
        self.stats.calibrations += 1
        cpr = self.config.counts_per_rev
        old = self._phase
        assert old is not None
        self._phase = phase
        # the next crossing of the new phase at least half a turn after the passage just measured
        last = float(self._buf.get("encoder", centre))
        m = math.ceil((last + 0.5 * cpr - phase.centre_counts) / cpr)
        self._target = phase.centre_counts + cpr * m
        self._scan = centre + 1
        self.stats.notes.append(
            f"sample {centre}: patch phase re-found at {phase.centre_counts:.0f} counts "
            f"(was {old.centre_counts:.0f})"
        )

    # ------------------------------------------------------------------------ the record
    def _estimate(self, passage: Passage, ready: int) -> RevolutionEstimate:
        cfg = self.config
        fs = float(cfg.sample_rate_hz)
        irregular = passage.irregular
        rates = self._typicals.rate.median()
        if (
            passage.found
            and rates is not None
            and len(self._typicals.rate.values) >= 2
            and abs(passage.rate / rates - 1.0) > cfg.features.speed_jump
        ):
            irregular |= SPEED_JUMP
        bits = passage.sample_bits
        flags = {
            "flag_incomplete": passage.revolution < 0 or passage.at_edge,
            "flag_irregular": irregular != 0,
            "flag_patch_not_found": not passage.found,
            "flag_patch_doubtful": passage.doubt != 0,
            "flag_clipped": bool(bits & Q_SATURATED),
            "flag_dropout": bool(bits & (Q_DROPOUT | Q_SPIKE)),
            "flag_nan": bool(bits & Q_NAN),
            "flag_no_estimate": False,
        }
        usable = not any(flags.values())
        reasons: list[str] = []
        if not usable:  # the usual revolution has none: no names looked up
            reasons += [
                *irregular_names(irregular),
                *problem_names(passage.problem),
                *doubt_names(passage.doubt),
            ]
            if passage.doubt & RUN_DOUBTFUL and self._phase is not None and self._phase.doubt:
                reasons.append(self._phase.doubt)
            reasons += [name for bit, name in _SAMPLE_REASONS.items() if bits & bit]
            if flags["flag_incomplete"]:
                reasons.append(
                    "before the first index pulse" if passage.revolution < 0 else "at the stream's edge"
                )
        forces = {"Fx": math.nan, "Fy": math.nan, "Fz": math.nan}
        trust: dict[str, ForceTrust] = {}
        if self.predict is not None and passage.found:
            estimated = self.predict(passage.revolution, passage.windows, usable)
            trust = getattr(estimated, "trust", trust)
            if usable or cfg.estimate_flagged:
                forces |= estimated
            else:  # the forces are not given: neither are their intervals
                trust = {force: t.without_interval() for force, t in trust.items()}
            if usable and not all(math.isfinite(v) for v in estimated.values()):
                flags["flag_no_estimate"] = True
                reasons.append("a model could not estimate this revolution")
        speed = passage.omega_rad_s * cfg.unloaded_radius_m * 3.6
        self.stats.estimates += 1
        record = RevolutionEstimate(
            revolution=passage.revolution,
            t_center_s=(passage.c_sample if passage.found else passage.centre) / fs,
            t_ready_s=(ready - 1) / fs,
            speed_kph=speed,
            omega_rad_s=passage.omega_rad_s,
            forces=forces,
            flags=flags,
            reason=", ".join(reasons) or None,
            b_deg=passage.b_deg,
            c_deg=passage.c_deg,
            d_deg=passage.d_deg,
            c_sample=passage.c_sample,
            t_a_s=passage.a_sample / fs,
            t_e_s=passage.e_sample / fs,
            windows=passage.windows if passage.found else None,
            trust=trust,
        )
        if record.usable:
            self.stats.usable += 1
        return record

    # ------------------------------------------------------------------------ memory
    def _trim(self) -> None:
        """Forget what no event will read again; at least a fixed history behind the newest sample
        is kept (the phase search after lost patches reads the last ``warmup_revs`` turns)."""
        if self._buf.size < 2 * self._history:
            return
        keep = self._buf.end - self._history
        if self._sign:  # pulses are looked for from the cursor on (and read half a fit before it)
            keep = min(keep, self._pulse_cursor - self._pulse_half - 1)
        if self._phase is None:
            keep = min(keep, self._warmup_from)
        elif self._plan is not None:
            keep = min(keep, self._scan - self._plan.length)
        for _, kind, _, payload in self._events:
            if kind == _PULSE:
                keep = min(keep, int(payload) - self._pulse_half - 1)  # type: ignore[arg-type]
            elif self._plan is not None:  # the plan has not changed since the passage was queued
                keep = min(keep, int(payload[0]) - self._plan.length)  # type: ignore[index]
        self._buf.trim(keep)
        self._suspects.forget_before(self._buf.base)


def _slowest_turn(encoder: np.ndarray, counts_per_rev: int, mean_rate: float) -> float:
    """Counts per sample of the slowest whole turn of increasing counts (the mean if they are not)."""
    turns = int((int(encoder[-1]) - int(encoder[0])) // counts_per_rev)
    if turns < 1:
        return mean_rate
    marks = np.searchsorted(encoder, encoder[0] + counts_per_rev * np.arange(turns + 1))
    steps = np.diff(marks)
    if (steps <= 0).any() or (np.diff(encoder) < 0).any():
        return mean_rate
    return float(counts_per_rev / steps.max())


_SAMPLE_REASONS = {
    Q_NAN: "NaN samples",
    Q_SATURATED: "saturated samples",
    Q_DROPOUT: "slip-ring dropout",
    Q_SPIKE: "slip-ring spike",
}


def _plain(ax, ay, az, encoder, index) -> bool:
    """Are the channels 1-D numpy arrays of one length, with integer counts (the DAQ's own)?

    Those go straight into the buffer; anything else (lists, float counts with NaN, arrays of
    unequal lengths) goes through ``_check_chunk``.
    """
    arrays = (ax, ay, az, encoder, index)
    if not all(type(a) is np.ndarray and a.ndim == 1 for a in arrays):
        return False
    n = encoder.shape[0]
    return (
        ax.shape[0] == n
        and ay.shape[0] == n
        and az.shape[0] == n
        and index.shape[0] == n
        and encoder.dtype.kind == "i"
        and index.dtype.kind in "biu"
        and ax.dtype.kind == "f"
        and ay.dtype.kind == "f"
        and az.dtype.kind == "f"
    )


def _check_chunk(ax, ay, az, encoder, index) -> dict[str, np.ndarray]:
    """The chunk's channels as the buffer's types; arrays of unequal lengths are a ValueError."""
    raw_encoder = np.asarray(encoder).reshape(-1)
    raw_index = np.asarray(index).reshape(-1)
    try:
        axes = np.array([ax, ay, az], dtype=np.float32)
    except ValueError:
        axes = None
    n = raw_encoder.shape[0]
    if axes is None or axes.ndim != 2 or axes.shape[1] != n or raw_index.shape[0] != n:
        lengths = sorted({np.asarray(a).size for a in (ax, ay, az, encoder, index)})
        raise ValueError(f"the chunk's channels have different lengths {lengths}")
    if raw_encoder.dtype.kind == "f":  # counts arrive as floats: a NaN holds the last count
        raw_encoder = _hold_nan(raw_encoder)
    if raw_index.dtype.kind == "f":
        raw_index = np.nan_to_num(raw_index)
    return {AXES_BLOCK: axes, "encoder": raw_encoder.astype(np.int64, copy=False), "index": raw_index != 0}


def _hold_nan(values: np.ndarray) -> np.ndarray:
    bad = ~np.isfinite(values)
    if not bad.any():
        return values
    keep = np.where(bad, 0, np.arange(values.size))
    np.maximum.accumulate(keep, out=keep)
    out = values[keep]
    return np.where(np.isfinite(out), out, 0.0)


__all__ = ["Calibration", "Predictor", "StreamStats", "StreamingEstimator"]
