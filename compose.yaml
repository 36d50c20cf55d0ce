# The telesocial stack.
#
#   docker compose up      one container per service, plus the Zenoh router container
#                          (first: `telesocial users router-config --paths-as /secrets`)
#   telesocial up          the same services as local processes around an embedded
#                          router on tcp/127.0.0.1:7447 (the `zenoh` service is not run;
#                          TELESOCIAL_CONNECT is pointed at the local router)
#
# Both authenticate every session (a user per service and role, in ./.secrets, made on
# first start) and apply access control generated from the topic table. Another machine
# (an operator's laptop) joins over TLS: `--connect tls/<this host>:7447` with a user
# (README, "Access control").
name: telesocial

# What every telesocial service shares: one image (see Dockerfile), the router as
# its Zenoh entry point, the robot prefix, restart and network. Compose ignores
# top-level x-* keys; services merge this in with `<<: *service`.
x-telesocial-service: &service
  build: .
  image: telesocial:latest
  environment:
    TELESOCIAL_CONNECT: tls/zenoh:7447
    # Users, passwords and the router's CA (telesocial/secrets.py): each service logs
    # in as the user of its own name. Made by `telesocial users router-config` (README).
    TELESOCIAL_SECRETS: /secrets
    TELESOCIAL_ROBOT: ${TELESOCIAL_ROBOT:-robot}
    # One time base for the stack: the simulator's clock topic (telesocial/clock.py).
    # A stack on a real robot, with no simulator, sets wall.
    TELESOCIAL_CLOCK: sim
  depends_on: [zenoh]
  restart: unless-stopped
  networks: [telesocial]
  volumes: &secrets ["./.secrets:/secrets:ro"]

services:
  # The Zenoh router (version = the eclipse-zenoh Python package's). Every service
  # is a client of it; multicast scouting is off so no stray peer on the lab
  # network joins by itself.
  zenoh:
    image: eclipse/zenoh:1.10.2
    # Access control deny-by-default, user/password and TLS (telesocial/router_config.py):
    #   telesocial users router-config --listen tls/0.0.0.0:7447 --paths-as /secrets
    command: ["-c", "/secrets/router/router.json5"]
    volumes: *secrets
    ports: ["7447:7447"]
    restart: unless-stopped
    networks: [telesocial]

  # The simulated world with the expert pilot in it. It obeys base/cmd_vel. The pilot
  # picks the interaction target (pilot/target) but sends no commands, so the policy
  # drives: sim -> perception -> policy -> safety -> base/cmd_vel -> sim. Hand the
  # joystick back with a sim/control query {"op": "pilot", "commands": true}.
  sim:
    <<: *service
    # Its clock starts once the robot's services are serving, as a lockstep run's does.
    command:
      - python
      - -m
      - services.sim
      - --task
      - group
      - --pilot-target-only
      - --wait-for
      - perception,policy,safety,recorder

  # People tracking: laser + RGB-D fusion with a Kalman filter per person, in the odom
  # frame; follows the pilot's pilot/target choice. perception/tracks per sensor frame.
  perception:
    <<: *service
    command: ["python", "-m", "services.perception"]

  # The safety limiter, the only path to the base: mux, limits, proximity, watchdog,
  # e-stop; base/cmd_vel at 20 Hz, never silent. `telesocial estop [--reset]`.
  safety:
    <<: *service
    command: ["python", "-m", "services.safety"]

  # The active policy, hot-swappable mid-trial: acts on perception/tracks, publishes
  # policy/cmd_vel (to safety) and policy/status; `telesocial policy list|use|shadow|
  # promote|status`. It starts with DBSoC trained on the group task; every artifact in
  # ./models (models/README.md) is one `telesocial policy use NAME@DIR` away.
  policy:
    <<: *service
    command:
      - python
      - -m
      - services.policy
      - --policy
      - dbsoc
      - --artifact
      - models/dbsoc-group
      - --model-dir
      - models
    volumes: ["./models:/app/models", "./.secrets:/secrets:ro"]

  # Records everything under the robot prefix to ./recordings (MCAP, rotated,
  # flushed every 0.5 s); control it with `telesocial record start|stop|split|status`.
  recorder:
    <<: *service
    command: ["python", "-m", "services.recorder", "--dir", "recordings"]
    volumes: ["./recordings:/app/recordings", "./.secrets:/secrets:ro"]

  # The web console: watch, steer and judge the robot from a browser. `telesocial up`:
  # http://127.0.0.1:8080/, log in with a user of ./.secrets. Off loopback (in Docker the
  # published port reaches the container's own address: TELESOCIAL_CONSOLE_LISTEN=
  # 0.0.0.0:8080 docker compose up) it serves HTTPS only, with a certificate of the
  # stack's CA (README, "Console"). It logs in to Zenoh as its own user, `console`
  # (role operator), and checks each person's own role before it acts for them.
  console:
    <<: *service
    command:
      - python
      - -m
      - services.console
      - --listen
      - ${TELESOCIAL_CONSOLE_LISTEN:-127.0.0.1:8080}
    ports: ["8080:8080"]

  # The robot live in the Foxglove app: every topic as a JSON channel and a top-down
  # 3D scene, read-only (user foxglove, role monitor), on ws://127.0.0.1:8765, behind
  # an Origin check; reach it over an SSH tunnel, or open it with --host 0.0.0.0 --tls
  # --token (refused off loopback without both: README, "Foxglove").
  foxglove:
    <<: *service
    command: ["python", "-m", "services.foxglove"]

  # Adding a service takes three lines (tests/test_compose_file.py checks that
  # services/<name> exists and that the shared part is there):
  #
  # example:
  #   <<: *service
  #   command: ["python", "-m", "services.example"]

networks:
  telesocial:
    driver: bridge
