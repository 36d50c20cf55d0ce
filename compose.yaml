# The telesocial stack.
#
#   docker compose up      one container per service, plus the Zenoh router container
#   telesocial up          the same services as local processes around an embedded
#                          router on tcp/127.0.0.1:7447 (the `zenoh` service is not run;
#                          TELESOCIAL_CONNECT is pointed at the local router)
#
# Another machine (a remote monitor) joins with `--connect tcp/<this host>:7447`.
name: telesocial

# What every telesocial service shares: one image (see Dockerfile), the router as
# its Zenoh entry point, the robot prefix, restart and network. Compose ignores
# top-level x-* keys; services merge this in with `<<: *service`.
x-telesocial-service: &service
  build: .
  image: telesocial:latest
  environment:
    TELESOCIAL_CONNECT: tcp/zenoh:7447
    TELESOCIAL_ROBOT: ${TELESOCIAL_ROBOT:-robot}
  depends_on: [zenoh]
  restart: unless-stopped
  networks: [telesocial]

services:
  # The Zenoh router (version = the eclipse-zenoh Python package's). Every service
  # is a client of it; multicast scouting is off so no stray peer on the lab
  # network joins by itself.
  zenoh:
    image: eclipse/zenoh:1.10.2
    command: ["--no-multicast-scouting", "--listen", "tcp/0.0.0.0:7447"]
    ports: ["7447:7447"]
    restart: unless-stopped
    networks: [telesocial]

  # The simulated world with the expert pilot in the loop. It obeys base/cmd_vel,
  # so the live path is pilot -> safety -> base/cmd_vel -> sim.
  sim:
    <<: *service
    command: ["python", "-m", "services.sim", "--task", "group"]

  # The safety limiter, the only path to the base: mux, limits, proximity, watchdog,
  # e-stop; base/cmd_vel at 20 Hz, never silent. `telesocial estop [--reset]`.
  safety:
    <<: *service
    command: ["python", "-m", "services.safety"]

  # Records everything under the robot prefix to ./recordings (MCAP, rotated,
  # flushed every 0.5 s); control it with `telesocial record start|stop|split|status`.
  recorder:
    <<: *service
    command: ["python", "-m", "services.recorder", "--dir", "recordings"]
    volumes: ["./recordings:/app/recordings"]

  # Adding a service takes three lines (tests/test_compose_file.py checks that
  # services/<name> exists and that the shared part is there):
  #
  # example:
  #   <<: *service
  #   command: ["python", "-m", "services.example"]

networks:
  telesocial:
    driver: bridge
