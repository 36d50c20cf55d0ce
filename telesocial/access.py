"""Who may do what on a robot's keys: the roles, their grants, and the router's ACL.

Everything here comes from the topic table (schemas/topics.py: each topic's
`put_by` and `read_by`, each queryable's `ANSWERED_BY`), so the router's rules
are never written by hand a second time. The router runs Zenoh's access
control deny-by-default: a session is matched to a role by the user name it
authenticated with (telesocial/secrets.py), and may do exactly what its role's
grants allow.

Roles, one per purpose:
- the services (sim, perception, policy, safety, recorder): their own keys;
  `sim` is the robot alone (the simulator, or a real base and its sensor
  drivers), and on a ROS 2 domain the ROS side of the robot (it puts `/scan`
  and `/odom` and reads `/cmd_vel`, as a ROS base driver does);
- `ros2`, the ROS 2 bridge (services/ros2): reads `base/cmd_vel` and puts it on
  the ROS `/cmd_vel` key, and nothing else there; reads the ROS `/scan` and
  `/odom` and puts them as `sensors/laser` and `base/odom`;
- `replay`, `telesocial replay`: sensors, odometry, the clock and the truth, and
  no command: a recording played back cannot drive the robot (replaying
  commands takes `--commands` and a user whose role may put them);
- `operator`: policy, safety, recorder and sim control, the e-stop,
  `pilot/cmd_vel` teleop and the pilot's target, feedback and annotations,
  and reads everything;
- `visitor`: the feedback button, and reads everything;
- `monitor`: reads everything;
- `launcher`: `telesocial up --no-router` looking for a running stack (liveliness only).

Who may say a service is alive, and answer its stats, is decided per *user*,
not per role: only the user named after a service (`SERVICE_OF_USER`: the
five services, the bridge, the replay tool, and `console` and `foxglove`, which
log in with the operator's and the monitor's role) may declare
`alive/<service>/*` and answer `node/<service>/stats`. A second user of the
monitor role cannot pose as the Foxglove service (nor a probe of the safety
role as the limiter), and `telesocial up --replace`, which signals the pids
those tokens name, only ever reads tokens the services themselves made. The
router gets one subject per user for this (Zenoh ACL subjects by user name).

The ROS 2 keys live outside the robot prefix, where rmw_zenoh puts a domain's
topics (`<domain>/<topic>/<type>/<hash>`) and its graph's liveliness
(`@ros2_lv/<domain>/...`): `ros2_grants` gives the bridge and the robot side
exactly the topics named above on one domain, and both the graph tokens.

What Zenoh does with a denied operation, and so what a user sees: a denied
put is dropped without a word, a denied query gets no reply, a denied
subscriber receives nothing. Sessions opened inside the router's own process
are not filtered at all, which is why no service runs inside `telesocial up`'s
router process.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from schemas.topics import ALIVE, ANSWERED_BY, NODE_STATS, TOPICS

SERVICE_ROLES = ("sim", "perception", "policy", "safety", "recorder")
#: The ROS 2 bridge and the replay tool: roles of their own, so that neither shares
#: the robot's rights (telesocial/access.py's module doc).
TOOL_ROLES = ("ros2", "replay")
HUMAN_ROLES = ("operator", "visitor", "monitor")
LAUNCHER_ROLE = "launcher"
ROLES = (*SERVICE_ROLES, *TOOL_ROLES, *HUMAN_ROLES, LAUNCHER_ROLE)
#: Services that log in with a human role (their user is named after the service): the
#: console acts for the people logged in to it, Foxglove reads as a monitor.
SERVICE_USERS: dict[str, str] = {"console": "operator", "foxglove": "monitor"}
#: The users that may be alive as a service and answer its stats, and the role each must
#: have for it: a user of another role by that name gets no such right.
SERVICE_OF_USER: dict[str, str] = {
    **{role: role for role in (*SERVICE_ROLES, *TOOL_ROLES)},
    **SERVICE_USERS,
}
ROS_DOMAIN_ENV = "ROS_DOMAIN_ID"
#: The ROS 2 topics of the bridge (services/ros2 defaults), as rmw_zenoh names them.
ROS_CMD_VEL, ROS_SCAN, ROS_ODOM = "cmd_vel", "scan", "odom"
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
    for name, service in ANSWERED_BY.items():
        if role == service:
            g.answer.add(name)
        if role == "operator":
            g.query.add(name)
    return g


def service_of(user: str, role: str) -> str | None:
    """The service `user` may announce and answer stats for: its own name, if that is a
    service's and the user has that service's role; None for everyone else."""
    return user if SERVICE_OF_USER.get(user) == role else None


def own_grants(user: str, role: str) -> Grants:
    """What `user` may do besides its role's grants: be alive as its service, and
    answer that service's stats (nothing for a user that is not a service's)."""
    g = Grants()
    service = service_of(user, role)
    if service is not None:
        g.token.add(f"{ALIVE}/{service}/*")
        g.answer.add(NODE_STATS.format(service=service))
    return g


def ros_domain() -> int:
    """The ROS 2 domain id the bridge and the router's rules use ($ROS_DOMAIN_ID, default 0)."""
    raw = os.environ.get(ROS_DOMAIN_ENV, "0") or "0"
    if not raw.isdigit() or int(raw) > 232:  # ROS 2's documented range
        raise ValueError(f"${ROS_DOMAIN_ENV} must be an integer in 0..232, not {raw!r}")
    return int(raw)


def ros_topic_key(domain: int, topic: str) -> str:
    """Every key of one ROS 2 topic of `domain` under rmw_zenoh (any type and hash)."""
    return f"{domain}/{topic}/**"


def ros_graph_key(domain: int) -> str:
    """The liveliness tokens of a ROS 2 domain's graph (`@` chunks match only by name)."""
    return f"@ros2_lv/{domain}/**"


def ros2_grants(role: str, domain: int) -> Grants:
    """What `role` may do on ROS 2 domain `domain`'s keys (absolute key expressions):
    the bridge puts `/cmd_vel` and reads `/scan` and `/odom`, the robot side (a ROS
    base driver, role sim) the other way round; both take part in the graph."""
    g = Grants()
    cmd_vel, scan, odom = (ros_topic_key(domain, t) for t in (ROS_CMD_VEL, ROS_SCAN, ROS_ODOM))
    if role == "ros2":
        g.put.add(cmd_vel)
        g.sub.update((scan, odom))
    elif role == "sim":
        g.put.update((scan, odom))
        g.sub.add(cmd_vel)
    else:
        return g
    g.token.add(ros_graph_key(domain))
    g.watch.add(ros_graph_key(domain))
    return g


def may(role: str | None, operation: str, key: str, user: str | None = None) -> bool:
    """Whether `role` (None: no credentials) may do `operation` on relative `key`:
    the exact answer of the generated rules for a concrete key, wildcards in the
    grants included (key expressions intersect the Zenoh way). With `user`, that
    user's own grants count too (`own_grants`: a service's liveliness and stats)."""
    if role is None:
        return False
    import zenoh

    target = zenoh.KeyExpr(f"r/{key}")
    grants = grants_of(role).keys(operation)
    if user is not None:
        grants = grants | own_grants(user, role).keys(operation)
    return any(zenoh.KeyExpr(f"r/{grant}").includes(target) for grant in grants)


def may_outside(role: str | None, operation: str, key: str, domain: int | None = None) -> bool:
    """Whether `role` may do `operation` on an absolute `key` outside every robot prefix:
    only the ROS 2 grants reach there (`ros2_grants`)."""
    if role is None:
        return False
    import zenoh

    domain = ros_domain() if domain is None else domain
    target = zenoh.KeyExpr(key)
    grants = ros2_grants(role, domain).keys(operation)
    return any(zenoh.KeyExpr(grant).includes(target) for grant in grants)


def _intersects(a: str, b: str) -> bool:
    import zenoh

    return bool(zenoh.KeyExpr(f"r/{a}").intersects(zenoh.KeyExpr(f"r/{b}")))


def _robot_declared() -> set[str]:
    """Where a declaration under the robot can be: anywhere, and the state topics' `@adv`."""
    return {"**", *(f"{name}/{ADVANCED}" for name, t in TOPICS.items() if t.is_state)}


def _asked(answers: set[str]) -> set[str]:
    """The queries of any role that can reach one of these queryables, and their own keys."""
    asked = {q for other in ROLES for q in grants_of(other).query}
    return set(answers) | {q for q in asked if any(_intersects(q, k) for k in answers)}


def _rules(
    prefix: str, grants: Grants, declared: set[str], place: Callable[[str], str]
) -> list[dict[str, Any]]:
    """One allow rule per operation that `grants` has, flow and message (`OPERATIONS`);
    rule ids start with `prefix`, and `place` turns a grant's key into the router's."""
    out = []
    for operation, flows in OPERATIONS.items():
        keys = grants.keys(operation)
        if not keys:
            continue
        for flow, messages in flows.items():
            for message, which in messages.items():
                if which == "grant":
                    chosen = set(keys)
                elif which == "declared":
                    chosen = declared
                else:
                    chosen = _asked(keys)
                out.append(
                    {
                        "id": f"{prefix}:{operation}:{flow}:{message}",
                        "permission": "allow",
                        "flows": [flow],
                        "messages": [message],
                        "key_exprs": [place(k) for k in sorted(chosen)],
                    }
                )
    return out


def acl_config(robot: str, users: Mapping[str, str], domain: int | None = None) -> dict[str, Any]:
    """The router's `access_control` section: deny by default, and one subject per user
    (`users`: user name -> role) whose policy holds its role's rules (one per operation,
    flow and message, on the robot's keys and, for the ROS 2 roles, on ROS domain
    `domain`'s: default `ros_domain()`) and the user's own (`own_grants`)."""
    domain = ros_domain() if domain is None else domain
    for user, role in users.items():
        if role not in ROLES:
            raise ValueError(f"user {user!r} has unknown role {role!r}")

    def under_robot(key: str) -> str:
        return f"{robot}/{key}"

    ros_declared = {f"{domain}/**", ros_graph_key(domain)}
    rules: list[dict[str, Any]] = []
    role_ids: dict[str, list[str]] = {}
    for role in sorted(set(users.values()), key=ROLES.index):
        made = _rules(role, grants_of(role), _robot_declared(), under_robot)
        made += _rules(f"{role}:ros2-domain-{domain}", ros2_grants(role, domain), ros_declared, str)
        rules += made
        role_ids[role] = [r["id"] for r in made]
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for user, role in sorted(users.items()):
        own = _rules(f"user:{user}", own_grants(user, role), _robot_declared(), under_robot)
        rules += own
        subjects.append({"id": f"user:{user}", "usernames": [user]})
        policies.append(
            {
                "id": f"user:{user}",
                "rules": role_ids[role] + [r["id"] for r in own],
                "subjects": [f"user:{user}"],
            }
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def describe_roles(roles: Iterable[str] = ROLES, domain: int = 0) -> list[tuple[str, list[str]]]:
    """(role, lines) saying what each role may do, for `telesocial users roles` and the README:
    its grants under the robot, and on ROS 2 domain `domain`'s keys where it has any."""
    out = []
    for role in roles:
        lines = []
        for where, g in (("", grants_of(role)), ("ROS 2 ", ros2_grants(role, domain))):
            for operation in OPERATIONS:
                keys = sorted(k for k in g.keys(operation) if ADVANCED not in k)
                if keys:
                    lines.append(f"{where}{operation}: {', '.join(keys)}")
        if any(SERVICE_OF_USER[u] == role for u in SERVICE_OF_USER):
            users = ", ".join(u for u in SERVICE_OF_USER if SERVICE_OF_USER[u] == role)
            lines.append(f"alive and stats: only as its own service (user {users})")
        out.append((role, lines))
    return out
