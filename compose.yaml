# bioimp in containers: the same services as `bioimp up`, around an Eclipse Zenoh router.
#
#   export BIOIMP_API_TOKEN=$(python3 -c 'import secrets; print(secrets.token_urlsafe(32))')
#   docker compose up --build                          # router, sim, controller, supervisor, recorder
#   COMPOSE_PROFILES=gateway docker compose up --build # the Baxter gateway instead of the sim
#
# The robot side is chosen by profile (.env enables `sim` by default); with the gateway the
# controller runs on its internal clock (gateway-controller), as with `bioimp up`. Every service connects
# to the router by name; across machines only --connect changes (docs/deploy.md). The
# service command lines below are the ones tests/deploy runs (with only the endpoints changed).
#
# Placement: `bioimp up` puts the real-time pair (robot side + controller) on one CPU over a
# direct peer link. Here the pair still talks through the router container, and pinning the
# pair apart from the router made every hop a cross-CPU wake-up (worse than no pinning), while
# the peer link did not close the loop across the multi-host test's namespaces; so compose
# leaves CPUs to the host for now (docs/deploy.md "Real-time placement").

name: bioimp

x-bioimp: &bioimp
  image: bioimp:0.1.0
  build:
    context: .
    dockerfile: Dockerfile
  init: true # an init as PID 1 forwards SIGTERM and reaps; each service stops within 1 s
  restart: unless-stopped
  stop_grace_period: 5s
  environment:
    BIOIMP_ROBOT: ${BIOIMP_ROBOT:-baxter-left}
  depends_on: &needs-router
    router:
      condition: service_healthy
  healthcheck: &health
    interval: 10s
    timeout: 5s
    retries: 3
    start_period: 60s
    start_interval: 1s

services:
  router:
    image: eclipse/zenoh:1.10.2 # the zenohd matching eclipse-zenoh in the image (Dockerfile)
    restart: unless-stopped
    # REST (the healthcheck's probe) on the container's loopback only: on the network it
    # would let any neighbour put samples on any key.
    command: ["-c", "/etc/zenoh/router.json5", "--rest-http-port", "127.0.0.1:8000"]
    volumes:
      - ./deploy/router.json5:/etc/zenoh/router.json5:ro
    ports:
      - "${BIOIMP_ZENOH_BIND:-127.0.0.1}:7447:7447"
    healthcheck:
      <<: *health
      start_period: 10s
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:8000/@/*/router"]

  controller: &controller
    <<: *bioimp
    profiles: [sim]
    command: ["controller", "--preset", "sawing", "--connect", "tcp/router:7447"]
    # Real-time scheduling: SCHED_FIFO within rtprio and mlockall within memlock. Where the
    # host refuses (e.g. no RT budget for containers), the controller falls back and its
    # status says which scheduler it got.
    cap_add: [SYS_NICE]
    ulimits:
      rtprio: 99
      memlock:
        soft: -1
        hard: -1
    healthcheck:
      <<: *health
      test: ["CMD", "bioimp", "health", "controller", "--connect", "tcp/router:7447"]

  sim:
    <<: *bioimp
    profiles: [sim]
    command:
      ["sim", "--clock", "realtime", "--scenario", "sawing", "--connect", "tcp/router:7447"]
    # Started after the controller and so stopped before it: the robot side is the last
    # process up and the first one down.
    depends_on:
      <<: *needs-router
      controller:
        condition: service_healthy
    # The stepping thread at SCHED_FIFO 80, its Zenoh threads at 70 (bioimp.realtime).
    cap_add: [SYS_NICE]
    ulimits:
      rtprio: 99
    healthcheck:
      <<: *health
      test: ["CMD", "bioimp", "health", "robot", "--connect", "tcp/router:7447"]

  # With Baxter the controller ticks on its own 1 kHz clock: the robot publishes its state at
  # about 100 Hz, and the law's increments are per 1 ms tick.
  gateway-controller:
    <<: *controller
    profiles: [gateway]
    command:
      ["controller", "--preset", "sawing", "--clock", "internal", "--connect", "tcp/router:7447"]

  gateway:
    <<: *bioimp
    profiles: [gateway]
    command: ["gateway", "--connect", "tcp/router:7447"]
    environment:
      BIOIMP_ROBOT: ${BIOIMP_ROBOT:-baxter-left}
      # Passed through from your shell: Baxter's master (http://<serial>.local:11311) and
      # this host's address on the robot's network.
      ROS_MASTER_URI:
      ROS_IP:
    # ROS 1 opens a connection per topic from the robot back to this node, on ports it picks:
    # the gateway lives on the host's network, and reaches the router where compose
    # publishes it (127.0.0.1:7447 with the default BIOIMP_ZENOH_BIND).
    network_mode: host
    extra_hosts: ["router:127.0.0.1"]
    depends_on:
      <<: *needs-router
      gateway-controller:
        condition: service_healthy
    healthcheck:
      <<: *health
      test: ["CMD", "bioimp", "health", "robot", "--connect", "tcp/router:7447"]

  supervisor:
    <<: *bioimp
    command:
      [
        "supervisor",
        "--host", "0.0.0.0",
        "--port", "8000",
        "--state-dir", "/var/lib/bioimp",
        "--connect", "tcp/router:7447",
      ]
    environment:
      BIOIMP_ROBOT: ${BIOIMP_ROBOT:-baxter-left}
      BIOIMP_TOKENS: >-
        {"operator": "${BIOIMP_API_TOKEN:?set BIOIMP_API_TOKEN to the API write token (16+ characters, no spaces)}"}
    ports:
      - "${BIOIMP_DASHBOARD_BIND:-127.0.0.1}:${BIOIMP_DASHBOARD_PORT:-8000}:8000"
    volumes:
      - state:/var/lib/bioimp
    healthcheck:
      <<: *health
      test:
        [
          "CMD", "bioimp", "health", "supervisor",
          "--http", "http://127.0.0.1:8000/api/v1/healthz",
          "--connect", "tcp/router:7447",
        ]

  recorder:
    <<: *bioimp
    # A file per start: a restarted recorder must not overwrite what was recorded before.
    entrypoint: ["sh", "-c"]
    command:
      - exec bioimp record --out "/recordings/bioimp-$$(date -u +%Y%m%dT%H%M%SZ).mcap" --connect tcp/router:7447
    volumes:
      - recordings:/recordings
    healthcheck:
      <<: *health
      test: ["CMD", "bioimp", "health", "recorder", "--connect", "tcp/router:7447"]

volumes:
  state:
  recordings:
