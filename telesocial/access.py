"""Who may do what on a robot's keys: the roles, their grants, and the router's ACL.

Everything here comes from the topic table (schemas/topics.py: each topic's
`put_by` and `read_by`, each queryable's `ANSWERED_BY`), so the router's rules
are never written by hand a second time. The router runs Zenoh's access
control deny-by-default: a session is matched to a role by the user name it
authenticated with (telesocial/secrets.py), and may do exactly what its role's
grants allow.

Roles:
- the services (sim, perception, policy, safety, recorder): their own keys;
  `sim` is the robot side — a real base or sensor driver takes that role;
- `operator`: policy, safety, recorder and sim control, the e-stop,
  `pilot/cmd_vel` teleop and the pilot's target, feedback and annotations,
  and reads everything;
- `visitor`: the feedback button, and reads everything;
- `monitor`: reads everything;
- `launcher`: `telesocial up --no-router` looking for a running stack (liveliness only).

Services that are not roles of their own (`SERVICE_USERS`) log in as a user of
their name with an existing role: `foxglove` (the live viewer) reads as
`monitor`, `ros2` (the ROS 2 bridge) is the robot side, `sim`. Each may be
alive as itself and answer its own stats besides its role's grants. The ROS 2
bridge also needs keys outside the robot prefix, where rmw_zenoh puts ROS 2
topics (`<domain>/...`) and their liveliness (`@ros2_lv/<domain>/...`): the
`sim` role is granted those of one ROS domain (`ros2_keys`), nothing else
outside the robot.

What Zenoh does with a denied operation, and so what a user sees: a denied
put is dropped without a word, a denied query gets no reply, a denied
subscriber receives nothing. Sessions opened inside the router's own process
are not filtered at all, which is why no service runs inside `telesocial up`'s
router process.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from schemas.topics import ALIVE, ANSWERED_BY, NODE_STATS, TOPICS

SERVICE_ROLES = ("sim", "perception", "policy", "safety", "recorder")
HUMAN_ROLES = ("operator", "visitor", "monitor")
LAUNCHER_ROLE = "launcher"
ROLES = (*SERVICE_ROLES, *HUMAN_ROLES, LAUNCHER_ROLE)
#: Services that log in with another role (their user is named after the service):
#: they may be alive as themselves and answer their own stats, as a service role may.
SERVICE_USERS: dict[str, str] = {"console": "operator", "foxglove": "monitor", "ros2": "sim"}
#: Users `telesocial up` makes besides one per role: `telesocial replay` plays recorded
#: sensors and odometry back as the robot side, so its user has the robot's role.
TOOL_USERS: dict[str, str] = {"replay": "sim"}
#: The role that may use the keys of a ROS 2 domain (rmw_zenoh's, outside the robot).
ROS2_ROLE = "sim"
ROS_DOMAIN_ENV = "ROS_DOMAIN_ID"
#: Every message kind the ROS 2 bridge exchanges on ROS keys, both ways: its own
#: publishers, subscribers and liveliness tokens, and those of ROS 2 nodes.
ROS2_MESSAGES = (
    "put",
    "declare_subscriber",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
    "reply",
)
#: The roles that read every topic (and see every service's stats and liveliness).
READERS = ("recorder", "operator", "visitor", "monitor")
#: The suffix under which zenoh-ext's advanced publisher and subscriber of a state
#: topic meet: liveliness tokens, a cache queryable and its queries. `@` chunks are
#: verbatim in Zenoh: `**` never matches them, so they are granted by name.
ADVANCED = "@adv/**"

#: What each kind of grant lets the router pass, from the subject's side: the
#: messages it may send (ingress) and receive (egress), each on a set of keys:
#: - "grant": the grant's own key expressions;
#: - "declared": any declaration under the robot (`**` and the state topics'
#:   `@adv` keys). A publisher must learn of the subscribers whose key
#:   expression covers its key (the recorder's `robot/**`), or Zenoh's write-side
#:   filtering never sends its samples; the ACL matches a message only if the
#:   message's key is inside the rule's, so the rule names the whole robot;
#: - "asked": the queries of any role that reach this queryable (top's
#:   `node/*/stats` reaches `node/safety/stats`: a wildcard selector is not
#:   inside the queryable's own key).
OPERATIONS: dict[str, dict[str, dict[str, str]]] = {
    "put": {"ingress": {"put": "grant"}, "egress": {"declare_subscriber": "declared"}},
    "sub": {"ingress": {"declare_subscriber": "grant"}, "egress": {"put": "grant"}},
    "query": {
        "ingress": {"query": "grant"},
        "egress": {"reply": "grant", "declare_queryable": "declared"},
    },
    "answer": {
        "ingress": {"declare_queryable": "grant", "reply": "grant"},
        "egress": {"query": "asked"},
    },
    "token": {
        "ingress": {"liveliness_token": "grant"},
        "egress": {"declare_liveliness_subscriber": "declared"},
    },
    "watch": {
        "ingress": {"declare_liveliness_subscriber": "grant", "liveliness_query": "grant"},
        "egress": {"liveliness_token": "grant", "reply": "grant"},
    },
}


@dataclass
class Grants:
    """The key expressions (relative to the robot prefix) of each operation."""

    put: set[str] = field(default_factory=set)
    sub: set[str] = field(default_factory=set)
    query: set[str] = field(default_factory=set)
    answer: set[str] = field(default_factory=set)
    token: set[str] = field(default_factory=set)
    watch: set[str] = field(default_factory=set)

    def keys(self, operation: str) -> set[str]:
        return getattr(self, operation)

    def allows(self, operation: str, key: str) -> bool:
        """True if `key` (relative) is one of this operation's grants, as written."""
        return key in self.keys(operation)


def _state_plumbing(grants: Grants, topic: str) -> None:
    """An advanced publisher or subscriber of a state topic does all of these."""
    adv = f"{topic}/{ADVANCED}"
    for operation in ("token", "watch", "query", "answer"):
        grants.keys(operation).add(adv)


def grants_of(role: str) -> Grants:
    """What `role` may do, from the topic table; ValueError for an unknown role."""
    if role not in ROLES:
        raise ValueError(f"unknown role {role!r}; roles: {', '.join(ROLES)}")
    g = Grants()
    g.watch.add(f"{ALIVE}/**")
    if role == LAUNCHER_ROLE:
        return g
    reader = role in READERS
    if reader:
        g.sub.add("**")
        g.query.add(NODE_STATS.format(service="*"))
    for name, spec in TOPICS.items():
        if role in spec.put_by:
            g.put.add(name)
        if role in spec.read_by:
            g.sub.add(name)
        if spec.is_state and (role in spec.put_by or role in spec.read_by or reader):
            _state_plumbing(g, name)
    if role in SERVICE_ROLES:
        g.token.add(f"{ALIVE}/{role}/*")
        g.answer.add(NODE_STATS.format(service=role))
    for service, its_role in SERVICE_USERS.items():
        if role == its_role:
            g.token.add(f"{ALIVE}/{service}/*")
            g.answer.add(NODE_STATS.format(service=service))
    for name, service in ANSWERED_BY.items():
        if role == service:
            g.answer.add(name)
        if role == "operator":
            g.query.add(name)
    return g


def ros_domain() -> int:
    """The ROS 2 domain id the bridge and the router's rules use ($ROS_DOMAIN_ID, default 0)."""
    raw = os.environ.get(ROS_DOMAIN_ENV, "0") or "0"
    if not raw.isdigit() or int(raw) > 232:  # ROS 2's documented range
        raise ValueError(f"${ROS_DOMAIN_ENV} must be an integer in 0..232, not {raw!r}")
    return int(raw)


def ros2_keys(domain: int) -> list[str]:
    """The absolute key expressions of one ROS 2 domain under rmw_zenoh: its topics and
    its graph's liveliness tokens (`@` chunks match only by name, so that one is named)."""
    return [f"{domain}/**", f"@ros2_lv/{domain}/**"]


def may(role: str | None, operation: str, key: str) -> bool:
    """Whether `role` (None: no credentials) may do `operation` on relative `key`:
    the exact answer of the generated rules for a concrete key, wildcards in the
    grants included (key expressions intersect the Zenoh way)."""
    if role is None:
        return False
    import zenoh

    target = zenoh.KeyExpr(f"r/{key}")
    return any(
        zenoh.KeyExpr(f"r/{grant}").includes(target) for grant in grants_of(role).keys(operation)
    )


def _intersects(a: str, b: str) -> bool:
    import zenoh

    return bool(zenoh.KeyExpr(f"r/{a}").intersects(zenoh.KeyExpr(f"r/{b}")))


def _rule_keys(role: str, operation: str, which: str) -> set[str]:
    grants = grants_of(role).keys(operation)
    if which == "grant":
        return set(grants)
    if which == "declared":
        return {"**", *(f"{name}/{ADVANCED}" for name, t in TOPICS.items() if t.is_state)}
    # "asked": every role's query grant that can reach one of these queryables.
    asked = {q for other in ROLES for q in grants_of(other).query}
    return set(grants) | {q for q in asked if any(_intersects(q, k) for k in grants)}


def acl_config(robot: str, users: Mapping[str, str], domain: int | None = None) -> dict[str, Any]:
    """The router's `access_control` section: deny by default, one subject per role
    that has users (`users`: user name -> role), one rule per role, operation,
    flow and key set; and one rule for the ROS 2 role on ROS domain `domain`'s keys
    (default `ros_domain()`)."""
    domain = ros_domain() if domain is None else domain
    by_role: dict[str, list[str]] = {}
    for user, role in sorted(users.items()):
        if role not in ROLES:
            raise ValueError(f"user {user!r} has unknown role {role!r}")
        by_role.setdefault(role, []).append(user)
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for role in ROLES:
        if role not in by_role:
            continue  # a subject with no user names would match every session
        subjects.append({"id": role, "usernames": by_role[role]})
        ids = []
        for operation, flows in OPERATIONS.items():
            if not grants_of(role).keys(operation):
                continue
            for flow, messages in flows.items():
                for message, which in messages.items():
                    rule_id = f"{role}:{operation}:{flow}:{message}"
                    keys = sorted(_rule_keys(role, operation, which))
                    rules.append(
                        {
                            "id": rule_id,
                            "permission": "allow",
                            "flows": [flow],
                            "messages": [message],
                            "key_exprs": [f"{robot}/{k}" for k in keys],
                        }
                    )
                    ids.append(rule_id)
        if role == ROS2_ROLE:
            rule_id = f"{role}:ros2-domain-{domain}"
            rules.append(
                {
                    "id": rule_id,
                    "permission": "allow",
                    "flows": ["ingress", "egress"],
                    "messages": list(ROS2_MESSAGES),
                    "key_exprs": ros2_keys(domain),
                }
            )
            ids.append(rule_id)
        policies.append({"id": role, "rules": ids, "subjects": [role]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def describe_roles(roles: Iterable[str] = ROLES) -> list[tuple[str, list[str]]]:
    """(role, lines) saying what each role may do, for `telesocial users roles` and the README."""
    out = []
    for role in roles:
        g = grants_of(role)
        lines = []
        for operation in OPERATIONS:
            keys = sorted(k for k in g.keys(operation) if ADVANCED not in k)
            if keys:
                lines.append(f"{operation}: {', '.join(keys)}")
        out.append((role, lines))
    return out
