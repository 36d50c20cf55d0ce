"""The primary interaction target: which track is the person the pilot chose.

The pilot's selection (`pilot/target`) is a new choice when the pilot changes
its mind, else a refresh of the standing one, which the tracker has taken
already and ignores (common.ChoiceFilter): a point clicked in the robot frame
(or a track id). A new choice is kept as a point in the
odom frame until a track there exists: the nearest confirmed track within
`select_radius`, else the nearest tentative one (at the start of an episode no
track is confirmed yet). The binding is by track id, so the target keeps its
identity for as long as the tracker keeps the track, occlusions included.

When no track is there (the person is hidden behind the one in front, as in a
pair walking in line), or when the target's track is deleted (lost for longer
than even the target is allowed), a *search* begins at that point:

- the point moves with the person's *companion*, when there is one: the track
  that hides the chosen point, or for a lost target the nearest track that
  walked with it (similar velocity). People hidden behind someone mostly move
  with them. Without a companion it moves on with the target's last velocity
  for at most a second (people stop);
- a track that was already there when the search began is not a candidate
  as it is (a lost target's search starts from where it was last seen; a
  passer-by who comes near that place later is not the target);
- a track that *appears* after the search began (is born, or is seen again
  after going unseen for `relink_min_gap` since about when the search began)
  within a radius of the point that
  grows at `reacquire_speed` (how far the person could have walked) up to
  `reacquire_radius_max` (`companion_radius_max` when the point moves with a
  companion: then it is known better), is taken once it is confirmed and its
  detection rate is at least `reacquire_min_rate` (a furniture leg confirmed
  by chance must not steal the target before its low detection rate gives it
  away). Where a track appears matters, not only where it is: a person coming
  out from behind their companion is seen right there, while a passer-by who
  walks up to the pair was first seen somewhere else. For a lost target, the
  tracks born since shortly before it was last seen count as appeared too
  (one may have started on its own last detections).

A tentative track that was bound and dies unconfirmed was not a person: the
search it ended goes on. After `lost_timeout` the search is given up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

#: Born this long before the target was last seen still counts as born after it:
#: a track started on the target's own detections in its last frames is a candidate.
_BORN_MARGIN = 0.3
#: The lost target's last velocity carries it on for at most this long (s): people stop.
_CARRY = 1.0
#: A selection takes a track already there only this soon after it is made (s).
_GRACE = 0.25
#: How long after a selection the tracker still looks for who hides the chosen point (s).
_COMPANION_WINDOW = 1.0
#: A companion this fast (m/s) is walking: its velocity says which way the pair faces...
_WALKING = 0.3
#: ...once its track is this old (s): a filter's first velocities are guesses.
_SETTLED = 1.0
#: A track bound beside a companion is on trial this long (s)...
_PROBATION = 3.0
#: ...and is not the person if it is this far (m) from the pair's place for them...
_PROBATION_RADIUS = 1.5
#: ...for this long (s): a passer-by who came out near the pair and walked on.
_PROBATION_AWAY = 0.5
#: ...and this far from the companion (a pair that changes formation can stand 1.6 m
#: apart; a passer-by walking on at 1 m/s is farther within the trial).
_PROBATION_APART = 2.0
#: A search beside a companion that found nobody for this long (s) takes the person
#: who walks with the companion (`_walking_with`).
_WALKER_AFTER = 3.0
#: How long a track let go on trial stays ruled out (s).
_EXCLUDED = 5.0


class TrackView(NamedTuple):
    """The tracker's tracks as the target keeper sees them (odom frame), row by row."""

    ids: np.ndarray
    xy: np.ndarray
    v: np.ndarray
    confirmed: np.ndarray
    born: np.ndarray
    rate: np.ndarray
    #: Where each track was when last seen (the filter's estimate then): a track
    #: coasting unseen drifts on its velocity, the person most likely did not.
    seen_xy: np.ndarray
    #: Seen this frame for the first time, or again after going unseen a while...
    appeared: np.ndarray
    #: ...and when it had last been seen before that (-inf: it was born now).
    seen_before: np.ndarray
    #: Looks unlike the target as last known (appearance.py): not the target.
    unlike: np.ndarray
    #: Looks like the target (cosine distance <= appearance_match): likely the target.
    alike: np.ndarray


@dataclass
class _Search:
    """Where to look for the target, since when, and who it may be walking with."""

    x: float
    y: float
    vx: float
    vy: float
    since: float
    #: Tracks born after this are new since the search began.
    born_after: float
    reacquire: bool
    companion: int | None = None
    #: The companion's position when the search began.
    cx: float = 0.0
    cy: float = 0.0
    #: The id of the target's track that was lost (a re-acquisition).
    lost_id: int | None = None
    #: The last centre worked out from the companion, kept if the companion goes.
    last: tuple[float, float] | None = None
    #: The formation: where the person is from the companion, in the companion's
    #: walking frame (forward, left), once the companion has been seen walking...
    body: tuple[float, float] | None = None
    #: ...and the companion's last walking heading (rad), kept while they stand;
    heading: float = 0.0
    #: where the formation puts the person now (a second centre beside `last`).
    formation: tuple[float, float] | None = None
    #: The tracks that appeared, since the search began, where the person could
    #: have been: the candidates.
    appeared_near: set[int] = field(default_factory=set)
    #: The tracks that appeared anywhere since the search began (found by looks).
    appeared_any: set[int] = field(default_factory=set)
    #: Whether the search has looked once (at the tracks born since `born_after`).
    started: bool = False
    #: Tracks found not to be the person (they left the pair): not taken again for
    #: `_EXCLUDED` s (by then a passer-by is far; a wrong call can be undone).
    excluded: dict[int, float] = field(default_factory=dict)
    #: Whether a track already right at the point is taken in the first `_GRACE` s (not
    #: after a release: who is right there is the person the target was confused with).
    grace: bool = True


@dataclass
class _Probation:
    """A binding beside a companion, on trial: the person must keep to the pair."""

    search: _Search
    track_id: int
    since: float
    #: Since when the bound track has been away from where the person should be.
    away_since: float | None = None


class TargetKeeper:
    """Binds the pilot's selection to a track id and keeps it, re-acquiring a lost target."""

    def __init__(
        self,
        select_radius: float,
        reacquire_speed: float,
        reacquire_radius_max: float,
        lost_timeout: float,
        reacquire_min_rate: float,
        companion_radius: float,
        companion_speed_diff: float,
        companion_radius_max: float,
        appearance_radius_max: float = 4.0,
    ) -> None:
        self.select_radius = select_radius
        self.reacquire_speed = reacquire_speed
        self.reacquire_radius_max = reacquire_radius_max
        self.lost_timeout = lost_timeout
        self.reacquire_min_rate = reacquire_min_rate
        self.companion_radius = companion_radius
        self.companion_speed_diff = companion_speed_diff
        self.companion_radius_max = companion_radius_max
        self.appearance_radius_max = appearance_radius_max
        self.target_id: int | None = None
        self._search: _Search | None = None
        self._probation: _Probation | None = None
        #: Bindings undone on trial (`review`): passers-by taken for the hidden person.
        self.unbound = 0
        #: The search that bound the target, while that track is still tentative.
        self._bound_from: _Search | None = None
        self.reacquired = 0
        #: Why the target is the track it is now: "selection" (the pilot's choice,
        #: bound), "reacquired" (a lost target's search took a track), "merged" (its
        #: track went on under another id), "revived" (a deleted track came back).
        #: A target switch event (services/perception/switches.py) carries it.
        self.reason = "selection"

    def reset(self) -> None:
        self.target_id = None
        self._search = None
        self._bound_from = None
        self._probation = None

    @property
    def searching(self) -> bool:
        return self._search is not None

    @property
    def on_probation(self) -> bool:
        return self._probation is not None

    # -- events ------------------------------------------------------------

    def select_point(
        self, x: float, y: float, stamp: float, tracks: TrackView, occluder: int | None
    ) -> None:
        """The pilot chose the person at (x, y), odom frame; `occluder` hides that point."""
        self.target_id = None
        self._bound_from = None
        self._probation = None
        # Tracks of the selection's own frame were there when the pilot chose: not new.
        self._search = self._with_companion(
            _Search(x, y, 0.0, 0.0, stamp, stamp, reacquire=False), tracks, occluder
        )

    def select_id(self, track_id: int) -> None:
        self.target_id = track_id
        self.reason = "selection"
        self._search = None
        self._bound_from = None
        self._probation = None

    def clear(self) -> None:
        self.reset()

    def deleted(self, row: int, seen: float, tracks: TrackView) -> None:
        """Track `row` of `tracks` is being deleted; if it is the target, search for it."""
        if int(tracks.ids[row]) != self.target_id:
            return
        self.target_id = None
        self._probation = None
        if not tracks.confirmed[row] and self._bound_from is not None:
            self._search = self._bound_from
        else:
            x, y = tracks.seen_xy[row].tolist()
            vx, vy = tracks.v[row].tolist()
            search = _Search(x, y, vx, vy, seen, seen - _BORN_MARGIN, reacquire=True)
            search.lost_id = int(tracks.ids[row])
            self._search = self._with_companion(search, tracks, self._walker(row, tracks))
        self._bound_from = None

    def released(self, old_id: int, row: int, stamp: float, tracks: TrackView) -> None:
        """The target's track (`old_id`, now row `row` under a new id) turned out to be on
        someone else, by their looks: search for the target from where the track was."""
        if old_id != self.target_id:
            return
        self.target_id = None
        self._bound_from = None
        self._probation = None
        x, y = tracks.xy[row].tolist()
        vx, vy = tracks.v[row].tolist()
        search = _Search(x, y, vx, vy, stamp, stamp - _BORN_MARGIN, reacquire=True)
        # Not taken back at once for being right there, but not ruled out: its looks are
        # learnt again from what the camera sees now, and if they are the target's after
        # all (the clash was a neighbour's detection), the search takes it by its looks.
        search.grace = False
        self._search = search

    def confirmed(self, track_ids: np.ndarray) -> None:
        """These tracks were just confirmed: a tentative target is a person after all."""
        if self._bound_from is not None and self.target_id in track_ids:
            self._bound_from = None

    def revived(self, track_id: int) -> None:
        """The tracker continues a deleted track under its old id: if it was the target, it is."""
        search = self._search
        if search is not None and search.lost_id == track_id and self.target_id is None:
            self.target_id = track_id
            self._search = None
            self.reacquired += 1
            self.reason = "revived"

    def merged(self, gone: int, kept: int) -> None:
        """Track `gone` goes on as `kept` (merged, or given an older id): the same person."""
        if gone == self.target_id:
            self.target_id = kept
            self.reason = "merged"
            if self._probation is not None:
                self._probation.track_id = kept

    # -- search ------------------------------------------------------------

    def _walker(self, row: int, tracks: TrackView) -> int | None:
        """The nearest confirmed track that walked with track `row` (similar velocity)."""
        others = np.arange(len(tracks.ids)) != row
        dist = np.hypot(*(tracks.xy - tracks.xy[row]).T)
        dv = np.hypot(*(tracks.v - tracks.v[row]).T)
        pool = (
            others
            & tracks.confirmed
            & (dist <= self.companion_radius)
            & (dv <= self.companion_speed_diff)
        )
        if not pool.any():
            return None
        return int(tracks.ids[np.flatnonzero(pool)[np.argmin(dist[pool])]])

    def _with_companion(self, search: _Search, tracks: TrackView, companion: int | None) -> _Search:
        if companion is not None:
            rows = np.flatnonzero(tracks.ids == companion)
            if len(rows):
                search.companion = companion
                search.cx, search.cy = tracks.xy[rows[0]].tolist()
        return search

    def companionless(self, stamp: float) -> tuple[float, float] | None:
        """The point of a fresh selection search that has no companion yet, else None.

        At the moment of the choice the person in front may not be tracked yet
        (just missed by both sensors): the tracker keeps looking for who hides
        the point for `_COMPANION_WINDOW` s and hands it in with `accompany`.
        """
        search = self._search
        if (
            search is None
            or search.reacquire
            or search.companion is not None
            or stamp - search.since > _COMPANION_WINDOW
        ):
            return None
        return search.x, search.y

    def accompany(self, companion: int, tracks: TrackView) -> None:
        if self._search is not None and self._search.companion is None:
            self._with_companion(self._search, tracks, companion)

    def resolve(self, stamp: float, tracks: TrackView) -> None:
        """Bind a pending selection or a lost target to a track, if one is there now."""
        search = self._search
        if search is None or self.target_id is not None:
            return
        elapsed = max(stamp - search.since, 0.0)
        if elapsed > self.lost_timeout:
            self._search = None
            return
        if not len(tracks.ids):
            return
        cx, cy = self._centre(search, elapsed, tracks, stamp)
        dist = np.hypot(tracks.xy[:, 0] - cx, tracks.xy[:, 1] - cy)
        if search.formation is not None:
            fx, fy = search.formation
            dist = np.minimum(dist, np.hypot(tracks.xy[:, 0] - fx, tracks.xy[:, 1] - fy))
        # Walking with a companion, the person is never far from the point carried along.
        cap = self.reacquire_radius_max if search.companion is None else self.companion_radius_max
        radius = min(self.select_radius + self.reacquire_speed * elapsed, cap)
        # Where a track appears matters, not only where it is: a person coming out from
        # behind their companion (or back into view) is seen again right there, while a
        # passer-by who walks up to the pair was first seen somewhere else.
        appeared = tracks.appeared if stamp > search.since else np.zeros(len(dist), bool)
        if not search.started:
            search.started = True
            if search.reacquire:  # born since the target was last seen: on its detections?
                appeared = appeared | (tracks.born > search.born_after)
        # A track seen again counts only if it had gone unseen by the time the search
        # began (it may be the hidden person); one seen meanwhile is someone else.
        hidden_since = tracks.seen_before <= search.since + _COMPANION_WINDOW
        new_here = appeared & hidden_since
        for row in np.flatnonzero(new_here & (dist <= radius)).tolist():
            tid = int(tracks.ids[row])
            if tid != search.companion:
                search.appeared_near.add(tid)
        search.appeared_any.update(tracks.ids[new_here].tolist())
        person = tracks.confirmed & (tracks.rate >= self.reacquire_min_rate) & ~tracks.unlike
        search.excluded = {k: v for k, v in search.excluded.items() if stamp - v < _EXCLUDED}
        excluded = np.isin(tracks.ids, list(search.excluded))
        person &= ~excluded
        candidate = np.isin(tracks.ids, list(search.appeared_near)) & person
        # Tracks already there count only as the pilot chooses: later, one that comes
        # near the hidden person's likely place is a passer-by, not them...
        existing = (dist <= self.select_radius) & ~excluded & (elapsed <= _GRACE)
        existing &= search.grace
        near = existing | (candidate & (dist <= radius))
        # ...unless it looks like the target: a lost target seen again by the camera is
        # found by its looks wherever it walked meanwhile (up to appearance_radius_max),
        # once it has appeared (been born, or seen again after a gap) since.
        by_looks = search.reacquire and not np.any(near)
        if by_looks:
            reach = min(
                self.select_radius + self.reacquire_speed * elapsed, self.appearance_radius_max
            )
            # Only one seen anew since: who stood in view all along is someone else,
            # however alike (two people in the same clothes).
            seen_anew = np.isin(tracks.ids, list(search.appeared_any))
            looks_like = person & tracks.alike & (dist <= reach) & seen_anew
            looks_like[np.isin(tracks.ids, [search.companion])] = False
            near = looks_like
        if not np.any(near) and elapsed >= _WALKER_AFTER:
            near = self._walking_with(search, tracks, stamp, person, dist)
        chosen = _nearest(dist, near, tracks.confirmed)
        if chosen is not None:
            self.target_id = int(tracks.ids[chosen])
            self.reason = "reacquired" if search.reacquire else "selection"
            self._search = None
            self._bound_from = None if tracks.confirmed[chosen] else search
            if search.companion is not None and not existing[chosen] and not by_looks:
                self._probation = _Probation(search, self.target_id, stamp)
            self.reacquired += search.reacquire

    def _walking_with(
        self, search: _Search, tracks: TrackView, stamp: float, person: np.ndarray, dist: np.ndarray
    ) -> np.ndarray:
        """Tracks that walk with the search's companion: near them, at their velocity.

        When nobody appeared where the hidden person should be (they came out of
        hiding while the search looked elsewhere, or under another track's id), the
        one who keeps pace with the companion, a track old enough for its velocity
        to mean something, within `reacquire_radius_max` of the search's centre, is
        the best guess, if it was born since the search began (who was there then
        is someone else: the person was hidden); the binding is on trial (`review`)
        like any other beside a companion.
        """
        none = np.zeros(len(tracks.ids), dtype=bool)
        rows = np.flatnonzero(tracks.ids == search.companion)
        if search.companion is None or not len(rows):
            return none
        c = rows[0]
        v = tracks.v[c]
        if math.hypot(*v.tolist()) < _WALKING:
            return none  # standing people: velocity says nothing about who is with whom
        near_companion = np.hypot(*(tracks.xy - tracks.xy[c]).T) <= self.companion_radius
        keeps_pace = np.hypot(*(tracks.v - v).T) <= self.companion_speed_diff
        settled = stamp - tracks.born >= _SETTLED
        # Not one already there when the search began: the person was hidden then.
        new = tracks.born > search.born_after
        out = person & near_companion & keeps_pace & settled & new
        out &= dist <= self.reacquire_radius_max
        out[c] = False
        return out

    def review(self, stamp: float, tracks: TrackView) -> None:
        """A binding on trial: undone if the bound track leaves the pair's formation.

        A person hidden behind their companion is found as a track that appears
        beside the companion; but so is a passer-by who comes out from behind the
        pair and walks on. For `_PROBATION` s after such a binding, a bound track
        `_PROBATION_RADIUS` from where the person should be (either centre of
        `_centre`) and `_PROBATION_APART` from the companion for `_PROBATION_AWAY` s
        is not them: the search goes on, and does not take that track again for
        `_EXCLUDED` s.
        """
        trial = self._probation
        if trial is None:
            return
        if self.target_id != trial.track_id or stamp - trial.since > _PROBATION:
            self._probation = None
            return
        search = trial.search
        mine = np.flatnonzero(tracks.ids == trial.track_id)
        if not len(mine) or not np.any(tracks.ids == search.companion):
            self._probation = None  # nobody left to judge the binding by
            return
        cx, cy = self._centre(search, stamp - search.since, tracks, stamp)
        x, y = tracks.xy[mine[0]].tolist()
        away = math.hypot(x - cx, y - cy)
        if search.formation is not None:
            away = min(away, math.hypot(x - search.formation[0], y - search.formation[1]))
        # Away from their place in the pair *and* from the companion: a pair that changes
        # formation (one steps beside the other) keeps them near each other.
        companion = tracks.xy[np.flatnonzero(tracks.ids == search.companion)[0]].tolist()
        apart = math.hypot(x - companion[0], y - companion[1])
        if away <= _PROBATION_RADIUS or apart <= _PROBATION_APART:
            trial.away_since = None
            return
        if trial.away_since is None:
            trial.away_since = stamp
        if stamp - trial.away_since < _PROBATION_AWAY:
            return
        search.excluded[trial.track_id] = stamp
        search.appeared_near.discard(trial.track_id)
        self.target_id = None
        self._bound_from = None
        self._probation = None
        self._search = search
        self.unbound += 1

    @staticmethod
    def _centre(
        search: _Search, elapsed: float, tracks: TrackView, stamp: float
    ) -> tuple[float, float]:
        """Where the searched-for person is likely to be now.

        With a companion, at the same offset from them as when the search began,
        and (`search.formation`, a second place to look) at the same place *in the
        pair's formation*: people walking together keep their places (one behind
        the other, side by side), so that offset is kept in the companion's
        walking frame and turns when the pair turns. The fixed offset alone looked
        beside the companion, after the pair turned a corner, for a person walking
        behind them; the formation alone swings with every wobble of a slow
        companion's heading. Either one finding the person is enough.
        """
        if search.companion is not None:
            rows = np.flatnonzero(tracks.ids == search.companion)
            if len(rows):
                x, y = tracks.xy[rows[0]].tolist()
                vx, vy = tracks.v[rows[0]].tolist()
                search.last = (search.x + x - search.cx, search.y + y - search.cy)
                settled = stamp - float(tracks.born[rows[0]]) >= _SETTLED
                if settled and math.hypot(vx, vy) >= _WALKING:
                    heading = math.atan2(vy, vx)
                    if search.body is None:
                        dx, dy = search.last[0] - x, search.last[1] - y
                        c, s = math.cos(heading), math.sin(heading)
                        search.body = (c * dx + s * dy, -s * dx + c * dy)
                    search.heading = heading
                if search.body is not None:
                    fx, fy = search.body
                    c, s = math.cos(search.heading), math.sin(search.heading)
                    search.formation = (x + c * fx - s * fy, y + s * fx + c * fy)
            if search.last is not None:
                return search.last
        carry = min(elapsed, _CARRY)
        return search.x + search.vx * carry, search.y + search.vy * carry


def _nearest(dist: np.ndarray, near: np.ndarray, confirmed: np.ndarray) -> int | None:
    """Index of the nearest confirmed track among `near`, else the nearest of them."""
    for pool in (near & confirmed, near):
        if pool.any():
            return int(np.flatnonzero(pool)[np.argmin(dist[pool])])
    return None
