"""The policy service's state machine: active, shadow, hot-swap, fallback. No Zenoh here.

`tick(tracks)` is one control step: it returns the active policy's command, the
shadow's (if any) and the events and status changes to publish, so the Zenoh
service stays a thin wrapper and a lockstep runner can drive the same object.

Swap protocol (`use`, `shadow`):

1. The candidate is loaded on a background thread; ticks never wait for it.
2. Warm-up: it is replayed, on that thread, every observation the service kept
   (the history ring, `warmup_max` messages, oldest first, from `reset()`), so its
   history / LSTM state is what it would be had it run all along. Replay runs in
   rounds until at most `handoff_lag` messages are left; the tick that switches
   replays those few (the messages that arrived meanwhile), so the state is exact
   up to the current message and the tick pays microseconds, not the warm-up.
3. Validation: every warm-up output must be finite and inside the base's envelope
   (an empty history is probed with one empty Tracks, then `reset()`).
4. The switch happens at a tick boundary; the tick's events hold a `swap`
   TrialEvent naming both policies and artifacts.
5. On a load or validation failure the active policy stays; the request's future
   carries the error.

A policy swapped out is kept (at most `keep_warm` of them) with its state and its
cursor into the history, so swapping back replays only what it missed: that is
what makes 200 swaps back and forth at 10 Hz cheap and still exact. When the
history ring has overflowed since a policy last ran, it is reset and replayed on
the whole ring instead (then `exact` is false in the swap event: the deviation
for DBSoC against the cap is measured by bench/policy_swap.py --deviation).

Fallback: an active policy that raises or returns a non-finite command is
replaced by `hardcoded` in the same tick, which then answers that tick; a
`fallback` event and the status say so. A failing shadow is dropped.
"""

from __future__ import annotations

import itertools
import math
import sys
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from schemas.messages import Header, PolicyStatus, Tracks, TrialEvent, Twist
from services.policy.base import LIMITS, Policy, clip_command
from services.policy.catalog import LoadError, Spec, parse_spec
from telesocial.config import ConfigError
from telesocial.errors import TelesocialError

#: What the service keeps at least, so that warm-up covers the paper's 20-step history.
MIN_HISTORY = 20
#: Background catch-up rounds before a warm-up gives up (replay slower than real time).
MAX_ROUNDS = 50
FALLBACK = "hardcoded"
#: Policies are built one at a time per process: seeded construction goes through
#: torch's global RNG (recurrent.build_seeded), which two threads would interleave.
_LOAD_LOCK = threading.Lock()


@dataclass(frozen=True)
class SwitcherConfig:
    """How much history to keep and replay, and what counts as slow.

    | field | default | why |
    |---|---|---|
    | `warmup_max` | 3000 | 5 min at 10 Hz; DBSoC at ~1.6 ms a step replays it in ~5 s |
    | `handoff_lag` | 2 | messages left for the switching tick: ~3 ms of DBSoC |
    | `keep_warm` | 4 | swapped-out policies kept warm (a few MB each) |
    | `period` | 0.1 s | the tracks period; a tick longer than it is an overrun |
    | `latency_window` | 1000 | ticks behind the p50 / p99 |
    | `divergence_window` | 50 | ticks behind the shadow divergence (5 s) |
    | `torch_threads` | 1 | intra-op threads of the warm-up thread: the tick thread needs a core |
    """

    warmup_max: int = 3000
    handoff_lag: int = 2
    keep_warm: int = 4
    period: float = 0.1
    latency_window: int = 1000
    divergence_window: int = 50
    torch_threads: int = 1

    def __post_init__(self) -> None:
        if not MIN_HISTORY <= self.warmup_max <= 1_000_000:
            raise ConfigError(
                "warmup_max", f"must be in [{MIN_HISTORY}, 1000000], got {self.warmup_max!r}"
            )
        if not 0 <= self.handoff_lag <= 100:
            raise ConfigError("handoff_lag", f"must be in [0, 100], got {self.handoff_lag!r}")
        if not 0 <= self.keep_warm <= 64:
            raise ConfigError("keep_warm", f"must be in [0, 64], got {self.keep_warm!r}")
        if not 0 < self.period <= 10:
            raise ConfigError("period", f"must be in (0, 10] s, got {self.period!r}")
        if not 1 <= self.torch_threads <= 64:
            raise ConfigError("torch_threads", f"must be in [1, 64], got {self.torch_threads!r}")
        for name in ("latency_window", "divergence_window"):
            if not 1 <= getattr(self, name) <= 1_000_000:
                raise ConfigError(name, f"must be in [1, 1000000], got {getattr(self, name)!r}")


class ValidationError(TelesocialError):
    """A candidate whose warm-up output is not finite or leaves the base's envelope."""


class BusyError(TelesocialError):
    """A swap or shadow request while another is being prepared."""


def check_command(v: float, omega: float, where: str) -> None:
    if not (math.isfinite(v) and math.isfinite(omega)):
        raise ValidationError(f"{where}: non-finite command ({v}, {omega})")
    eps = 1e-9
    if not (LIMITS.v_min - eps <= v <= LIMITS.v_max + eps and abs(omega) <= LIMITS.omega_max + eps):
        raise ValidationError(
            f"{where}: command ({v:.4g}, {omega:.4g}) outside the limits "
            f"v in [{LIMITS.v_min}, {LIMITS.v_max}], |omega| <= {LIMITS.omega_max}"
        )


def label(policy: Policy) -> str:
    return f"{policy.name}@{policy.artifact[:12]}" if policy.artifact else policy.name


@dataclass
class Slot:
    """A policy and how far through the history it has seen."""

    policy: Policy
    key: str
    #: Absolute index of the next message this policy has not seen (None: never ran).
    cursor: int | None = None


@dataclass
class _Job:
    kind: Literal["use", "shadow"]
    spec: Spec
    requested: float
    future: Future[dict[str, Any]] = field(default_factory=Future)
    slot: Slot | None = None
    ready: bool = False
    exact: bool = True
    steps: int = 0
    seconds: float = 0.0


@dataclass
class TickResult:
    command: Twist
    shadow: Twist | None
    events: list[TrialEvent]
    status_changed: bool


def identify_default(spec: Spec) -> str:
    return str(spec)


class PolicySwitcher:
    """Active and shadow policies over one stream of Tracks; thread-safe.

    `load(spec)` makes a fresh policy (LoadError on failure); `identify(spec)` names
    what a spec resolves to (e.g. `name@content_hash`), cheaply, so that a policy
    kept warm is found again. `tick` is called from one thread at a time.
    """

    def __init__(
        self,
        initial: Policy,
        load: Callable[[Spec], Policy],
        config: SwitcherConfig | None = None,
        *,
        identify: Callable[[Spec], str] = identify_default,
        clock: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] = time.time,
    ) -> None:
        self.config = config or SwitcherConfig()
        self._load = load
        self._identify = identify
        self._clock = clock
        self._wall = wall
        self._lock = threading.RLock()
        initial.reset()
        self._active = Slot(initial, self._key_of(initial), 0)
        self._shadow: Slot | None = None
        self._warm: OrderedDict[str, Slot] = OrderedDict()
        self._job: _Job | None = None
        self._promote: Future[dict[str, Any]] | None = None
        self._promote_requested = 0.0
        self._history: deque[Tracks] = deque(maxlen=self.config.warmup_max)
        self._next = 0  # absolute index of the next message
        self._latency: deque[float] = deque(maxlen=self.config.latency_window)
        self._divergence: deque[float] = deque(maxlen=self.config.divergence_window)
        self._outbox: list[TrialEvent] = []
        self.ticks = 0
        self.overruns = 0
        self.errors = 0
        self.swaps = 0
        self.fallbacks = 0
        self.failed_swaps = 0
        self.last_swap = ""
        self.last_error = ""
        self._changed = True

    @staticmethod
    def _key_of(policy: Policy) -> str:
        return f"{policy.name}@{policy.artifact}" if policy.artifact else policy.name

    # -- history --------------------------------------------------------

    @property
    def _oldest(self) -> int:
        return self._next - len(self._history)

    def _since(self, cursor: int) -> list[Tracks]:
        """History from absolute index `cursor` on (caller holds the lock)."""
        offset = max(0, cursor - self._oldest)
        return list(itertools.islice(self._history, offset, None))

    # -- requests (any thread) -----------------------------------------

    def use(self, spec: str | Spec) -> Future[dict[str, Any]]:
        """Make `spec` active at a tick boundary, after load, warm-up and validation."""
        return self._request("use", spec)

    def shadow(self, spec: str | Spec) -> Future[dict[str, Any]]:
        """Run `spec` beside the active policy, without control."""
        return self._request("shadow", spec)

    def _request(self, kind: Literal["use", "shadow"], spec: str | Spec) -> Future[dict[str, Any]]:
        spec = spec if isinstance(spec, Spec) else parse_spec(spec)
        key = self._identify(spec)  # LoadError for an unknown name or a missing artifact
        with self._lock:
            if self._job is not None:
                raise BusyError(
                    f"busy: {self._job.kind} {self._job.spec} is being prepared "
                    f"(for {1000 * (self._clock() - self._job.requested):.0f} ms)"
                )
            if key == self._active.key:
                if kind == "shadow":
                    raise LoadError(f"{spec} is the active policy; it cannot also be the shadow")
                done: Future[dict[str, Any]] = Future()
                done.set_result({"op": kind, "changed": False, **self._names()})
                return done
            if kind == "use" and self._shadow is not None and key == self._shadow.key:
                return self.promote()
            if kind == "shadow" and self._shadow is not None and key == self._shadow.key:
                done = Future()
                done.set_result({"op": kind, "changed": False, **self._names()})
                return done
            job = _Job(kind, spec, self._clock())
            job.slot = self._warm.pop(key, None)
            self._job = job
        threading.Thread(
            target=self._prepare, args=(job, key), name="policy-warmup", daemon=True
        ).start()
        return job.future

    def promote(self) -> Future[dict[str, Any]]:
        """The shadow becomes active at the next tick (it is warm: it ran on every tick)."""
        with self._lock:
            if self._shadow is None:
                raise LoadError("no shadow policy to promote")
            if self._promote is None:
                self._promote = Future()
                self._promote_requested = self._clock()
            return self._promote

    def stop_shadow(self) -> dict[str, Any]:
        with self._lock:
            if self._shadow is None:
                return {"op": "unshadow", "changed": False, **self._names()}
            old, self._shadow = self._shadow, None
            self._divergence.clear()
            self._keep(old)
            self._event("shadow_stop", f"shadow {label(old.policy)} stopped", policy=old.policy)
            return {"op": "unshadow", "changed": True, **self._names()}

    def take_events(self) -> list[TrialEvent]:
        """Events raised outside ticks (control ops), for the caller to publish now."""
        with self._lock:
            out, self._outbox = self._outbox, []
            return out

    # -- background warm-up ----------------------------------------------

    def _prepare(self, job: _Job, key: str) -> None:
        started = self._clock()
        try:
            self._limit_threads()
            slot = job.slot
            if slot is None:
                with _LOAD_LOCK:
                    slot = Slot(self._load(job.spec), key)
            job.slot = slot
            policy = slot.policy
            with self._lock:
                oldest, empty = self._oldest, not self._history
            if slot.cursor is None or slot.cursor < oldest:
                # Never ran, or the ring dropped what it missed: replay all we have.
                job.exact = oldest == 0
                policy.reset()
                slot.cursor = oldest
                if empty:
                    check_command(*policy.act(Tracks(header=Header())), f"{job.spec} probe")
                    policy.reset()
            for _ in range(MAX_ROUNDS):
                with self._lock:
                    if slot.cursor < self._oldest:
                        # The ring moved past us mid-replay: start over on what it holds.
                        policy.reset()
                        slot.cursor = self._oldest
                        job.exact = False
                    pending = self._since(slot.cursor)
                    if len(pending) <= self.config.handoff_lag:
                        job.steps += len(pending)  # replayed by the switching tick
                        job.seconds = self._clock() - started
                        job.ready = True
                        return
                for message in pending:
                    check_command(*policy.act(message), f"{job.spec} warm-up step {job.steps}")
                    slot.cursor += 1
                    job.steps += 1
            raise ValidationError(f"{job.spec}: warm-up did not catch up in {MAX_ROUNDS} rounds")
        except Exception as exc:  # a broken policy must never take the service down
            error = (
                exc
                if isinstance(exc, LoadError | ValidationError)
                else LoadError(f"{job.spec}: {type(exc).__name__}: {exc}")
            )
            with self._lock:
                self._job = None
                self._fail(job, error)

    def _limit_threads(self) -> None:
        # torch's intra-op thread count is per thread: a fresh thread would take every
        # core and spin against the tick thread. Only if torch is in use already.
        torch = sys.modules.get("torch")
        if torch is not None:
            torch.set_num_threads(self.config.torch_threads)

    def _fail(self, job: _Job, error: Exception) -> None:
        self.failed_swaps += 1
        self.errors += 1
        self.last_error = f"{job.kind} {job.spec} failed: {error}"
        self._event(f"{job.kind}_failed", self.last_error, reason=job.kind, requested=str(job.spec))
        job.future.set_exception(error)

    # -- the tick ---------------------------------------------------------

    def tick(self, tracks: Tracks) -> TickResult:
        """One control step on `tracks`: commands, events, whether the status changed."""
        with self._lock:
            started = self._clock()
            index = self._next
            self._history.append(tracks)
            self._next += 1
            resolved: list[tuple[Future[dict[str, Any]], dict[str, Any]]] = []
            if self._promote is not None:
                resolved.append((self._promote, self._do_promote(index)))
                self._promote = None
            job = self._job
            if job is not None and job.ready:
                self._job = None
                reply = self._finish(job, index)
                if reply is not None:
                    resolved.append((job.future, reply))
            command = self._act_active(tracks, index)
            shadow = self._act_shadow(tracks, index, command)
            duration = self._clock() - started
            self._latency.append(duration)
            self.ticks += 1
            if duration > self.config.period:
                self.overruns += 1
            for future, reply in resolved:
                # Honest latency: from the request to this, its first command.
                reply["latency_ms"] = round(1000 * (self._clock() - reply.pop("_requested")), 3)
                future.set_result(reply)
            events, self._outbox = self._outbox, []
            changed = self._changed or bool(events)
            self._changed = False
            return TickResult(command, shadow, events, changed)

    def _replay_tail(self, slot: Slot, index: int, where: str) -> int:
        """Bring `slot` up to (not including) message `index`; the steps replayed."""
        assert slot.cursor is not None
        if slot.cursor < self._oldest:
            slot.policy.reset()
            slot.cursor = self._oldest
        steps = 0
        for message in self._since(slot.cursor)[: index - slot.cursor]:
            check_command(*slot.policy.act(message), f"{where} catch-up")
            slot.cursor += 1
            steps += 1
        return steps

    def _finish(self, job: _Job, index: int) -> dict[str, Any] | None:
        slot = job.slot
        assert slot is not None
        try:
            self._replay_tail(slot, index, str(job.spec))
        except Exception as exc:
            self._fail(job, ValidationError(str(exc)))
            return None
        if job.kind == "shadow":
            if self._shadow is not None:
                self._keep(self._shadow)
            self._shadow = slot
            self._divergence.clear()
            self._event(
                "shadow_start",
                f"shadow {label(slot.policy)}",
                policy=slot.policy,
                warmup_steps=job.steps,
                warmup_ms=round(1000 * job.seconds, 3),
                exact=job.exact,
            )
            return {
                "op": "shadow",
                "changed": True,
                "warmup_steps": job.steps,
                "warmup_ms": round(1000 * job.seconds, 3),
                "exact": job.exact,
                "_requested": job.requested,
                **self._names(),
            }
        previous = self._active
        self._keep(previous)
        self._active = slot
        return self._swapped(
            previous, "use", job.requested, steps=job.steps, seconds=job.seconds, exact=job.exact
        )

    def _do_promote(self, index: int) -> dict[str, Any]:
        assert self._shadow is not None
        previous, self._active, self._shadow = self._active, self._shadow, None
        self._divergence.clear()
        self._keep(previous)
        return self._swapped(previous, "promote", self._promote_requested, exact=True)

    def _swapped(
        self,
        previous: Slot,
        reason: str,
        requested: float,
        *,
        steps: int = 0,
        seconds: float = 0.0,
        exact: bool = True,
    ) -> dict[str, Any]:
        old, new = previous.policy, self._active.policy
        self.swaps += 1
        self.last_swap = f"{label(old)} -> {label(new)} ({reason}, warm-up {steps} steps)"
        self._event(
            "swap",
            self.last_swap,
            reason=reason,
            from_policy=old.name,
            from_artifact=old.artifact,
            to_policy=new.name,
            to_artifact=new.artifact,
            warmup_steps=steps,
            warmup_ms=round(1000 * seconds, 3),
            exact=exact,
        )
        return {
            "op": reason,
            "changed": True,
            "previous": old.name,
            "previous_artifact": old.artifact,
            "warmup_steps": steps,
            "warmup_ms": round(1000 * seconds, 3),
            "exact": exact,
            "_requested": requested,
            **self._names(),
        }

    def _act_active(self, tracks: Tracks, index: int) -> Twist:
        slot = self._active
        try:
            v, omega = slot.policy.act(tracks)
            check_command(v, omega, f"{slot.policy.name} act")
        except Exception as exc:
            v, omega = self._fall_back(slot, exc, tracks, index)
        else:
            v, omega = clip_command(v, omega)
        self._active.cursor = index + 1
        policy = self._active.policy
        return Twist(
            header=Header(stamp=tracks.header.stamp, frame="base_link"),
            v=v,
            omega=omega,
            source="policy",
            policy=policy.name,
            artifact=policy.artifact,
        )

    def _fall_back(
        self, failed: Slot, exc: Exception, tracks: Tracks, index: int
    ) -> tuple[float, float]:
        from services.policy.registry import create

        self.errors += 1
        self.last_error = f"{label(failed.policy)} failed at run time: {type(exc).__name__}: {exc}"
        if failed.policy.name == FALLBACK:
            return 0.0, 0.0  # the fallback itself failed: stand still, say so
        self.fallbacks += 1
        self._active = Slot(create(FALLBACK), FALLBACK, index)
        self._warm.pop(FALLBACK, None)
        self._event(
            "fallback",
            f"{self.last_error}; now {FALLBACK}",
            reason="fallback",
            from_policy=failed.policy.name,
            from_artifact=failed.policy.artifact,
            to_policy=FALLBACK,
            to_artifact="",
        )
        try:
            return clip_command(*self._active.policy.act(tracks))
        except Exception:
            return 0.0, 0.0

    def _act_shadow(self, tracks: Tracks, index: int, active: Twist) -> Twist | None:
        slot = self._shadow
        if slot is None:
            return None
        try:
            v, omega = slot.policy.act(tracks)
            check_command(v, omega, f"shadow {slot.policy.name} act")
        except Exception as exc:
            self.errors += 1
            self.last_error = f"shadow {label(slot.policy)} failed: {type(exc).__name__}: {exc}"
            self._shadow = None
            self._divergence.clear()
            self._event("shadow_failed", self.last_error, policy=slot.policy)
            return None
        slot.cursor = index + 1
        self._divergence.append(math.hypot(v - active.v, omega - active.omega))
        return Twist(
            header=Header(stamp=tracks.header.stamp, frame="base_link"),
            v=v,
            omega=omega,
            source="shadow",
            policy=slot.policy.name,
            artifact=slot.policy.artifact,
        )

    # -- bookkeeping ------------------------------------------------------

    def _keep(self, slot: Slot) -> None:
        """Keep a swapped-out policy warm (LRU, `keep_warm` of them)."""
        if self.config.keep_warm == 0:
            return
        self._warm.pop(slot.key, None)
        self._warm[slot.key] = slot
        while len(self._warm) > self.config.keep_warm:
            self._warm.popitem(last=False)

    def _event(self, kind: str, message: str, policy: Policy | None = None, **data: Any) -> None:
        if policy is not None:
            data = {"policy": policy.name, "artifact": policy.artifact, **data}
        self._outbox.append(
            TrialEvent(
                header=Header(stamp=self._wall(), frame="policy"),
                kind=kind,
                message=message[:4000],
                data={k: v for k, v in data.items() if v is not None},
            )
        )
        self._changed = True

    def _names(self) -> dict[str, Any]:
        a, s = self._active.policy, self._shadow.policy if self._shadow else None
        return {
            "active": a.name,
            "active_artifact": a.artifact,
            "active_path": a.artifact_path,
            "shadow": s.name if s else "",
            "shadow_artifact": s.artifact if s else "",
            "shadow_path": s.artifact_path if s else "",
        }

    @property
    def active(self) -> Policy:
        return self._active.policy

    @property
    def shadow_policy(self) -> Policy | None:
        return self._shadow.policy if self._shadow else None

    def divergence(self) -> float | None:
        """RMS over the last `divergence_window` ticks of |(v, ω)_shadow − (v, ω)_active|."""
        if not self._divergence:
            return None
        return float(np.sqrt(np.mean(np.square(self._divergence))))

    def latency_ms(self) -> tuple[float, float]:
        if not self._latency:
            return 0.0, 0.0
        p50, p99 = np.percentile(np.asarray(self._latency) * 1000.0, [50, 99])
        return float(p50), float(p99)

    def status_dict(self) -> dict[str, Any]:
        with self._lock:
            p50, p99 = self.latency_ms()
            job = self._job
            return {
                **self._names(),
                "shadow_divergence": self.divergence(),
                "ticks": self.ticks,
                "latency_p50_ms": round(p50, 3),
                "latency_p99_ms": round(p99, 3),
                "overruns": self.overruns,
                "errors": self.errors,
                "swaps": self.swaps,
                "failed_swaps": self.failed_swaps,
                "fallbacks": self.fallbacks,
                "last_swap": self.last_swap,
                "last_error": self.last_error,
                "preparing": None if job is None else f"{job.kind} {job.spec}",
                "history": len(self._history),
                "warmup_max": self.config.warmup_max,
                "kept_warm": list(self._warm),
            }

    def status_message(self, stamp: float | None = None) -> PolicyStatus:
        s = self.status_dict()
        return PolicyStatus(
            header=Header(stamp=self._wall() if stamp is None else stamp, frame="policy"),
            active=s["active"],
            active_artifact=s["active_artifact"],
            shadow=s["shadow"],
            shadow_artifact=s["shadow_artifact"],
            shadow_divergence=s["shadow_divergence"],
            ticks=s["ticks"],
            latency_p50_ms=s["latency_p50_ms"],
            latency_p99_ms=s["latency_p99_ms"],
            overruns=s["overruns"],
            errors=s["errors"],
            last_swap=s["last_swap"][:4000],
            last_error=s["last_error"][:4000],
        )
