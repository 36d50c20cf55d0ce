# A live feature-relevance trial (the second paper): the wizard drives the approach task,
# go and return past two confederates, now and then behaving badly on purpose; a visitor
# holds the button on bad behaviour:
#
#   telesocial up compose.relevance.yaml
#   telesocial feedback --visitor ana              # a person's button (hold a key)
#   telesocial relevance analyze --data recordings --out results/my-trial
#
# For a simulated visitor instead, add `--visitor strict` (or relaxed, proxemic,
# kinetic) to the sim's command. Same shared part as compose.yaml; no policy service:
# the wizard's commands go through safety to the base.
name: telesocial-relevance

x-telesocial-service: &service
  build: .
  image: telesocial:latest
  environment:
    TELESOCIAL_CONNECT: tls/zenoh:7447
    # Users, passwords and the router's CA (telesocial/secrets.py): each service logs
    # in as the user of its own name. Made by `telesocial users router-config` (README).
    TELESOCIAL_SECRETS: /secrets
    TELESOCIAL_ROBOT: ${TELESOCIAL_ROBOT:-robot}
    TELESOCIAL_CLOCK: sim
  depends_on: [zenoh]
  restart: unless-stopped
  networks: [telesocial]
  volumes: &secrets ["./.secrets:/secrets:ro"]

services:
  zenoh:
    image: eclipse/zenoh:1.10.2
    # Access control deny-by-default, user/password and TLS (telesocial/router_config.py):
    #   telesocial users router-config --listen tls/0.0.0.0:7447 --paths-as /secrets
    command: ["-c", "/secrets/router/router.json5"]
    volumes: *secrets
    ports: ["7447:7447"]
    restart: unless-stopped
    networks: [telesocial]

  # The approach task with the Wizard of Oz: 3 bad actions a minute, marked in sim/truth.
  sim:
    <<: *service
    command:
      - python
      - -m
      - services.sim
      - --task
      - approach
      - --wizard-rate
      - "3"
      - --wait-for
      - perception,safety,recorder

  perception:
    <<: *service
    command: ["python", "-m", "services.perception"]

  safety:
    <<: *service
    command: ["python", "-m", "services.safety"]

  recorder:
    <<: *service
    command: ["python", "-m", "services.recorder", "--dir", "recordings"]
    volumes: ["./recordings:/app/recordings", "./.secrets:/secrets:ro"]

networks:
  telesocial:
    driver: bridge
