# LAB BENCH ONLY: the bus in plain TCP, no certificates, no access control.
#
#   docker compose -f compose.yaml -f compose.plain.yaml up --build
#
# Anyone who can reach the router's port can then publish joint commands, set gains through
# the controller's queryable and reset the e-stop, skipping the supervisor, its validation
# and its audit. Use it only on a closed network you control; every service says so in its
# log at start ("plain TCP"). compose.yaml alone is the secure default (docs/deploy.md).
# Each command line here is compose.yaml's without --zenoh-config and with tcp/ for tls/
# (tests/deploy/test_compose.py checks it).
services:
  router:
    command: ["-c", "/etc/zenoh/router.json5", "--rest-http-port", "127.0.0.1:8000"]
    volumes:
      - ./deploy/router.json5:/etc/zenoh/router.json5:ro
  controller:
    command: ["controller", "--preset", "sawing", "--connect", "tcp/router:7447"]
    healthcheck:
      test: ["CMD", "bioimp", "health", "controller", "--connect", "tcp/router:7447"]
  sim:
    command:
      ["sim", "--clock", "realtime", "--scenario", "sawing", "--connect", "tcp/router:7447"]
    healthcheck:
      test: ["CMD", "bioimp", "health", "robot", "--connect", "tcp/router:7447"]
  gateway-controller:
    command:
      ["controller", "--preset", "sawing", "--clock", "internal", "--connect", "tcp/router:7447"]
    healthcheck:
      test: ["CMD", "bioimp", "health", "controller", "--connect", "tcp/router:7447"]
  gateway:
    command: ["gateway", "--connect", "tcp/router:7447"]
    healthcheck:
      test: ["CMD", "bioimp", "health", "robot", "--connect", "tcp/router:7447"]
  ros2-controller:
    command:
      ["controller", "--preset", "sawing", "--clock", "internal", "--connect", "tcp/router:7447"]
    healthcheck:
      test: ["CMD", "bioimp", "health", "controller", "--connect", "tcp/router:7447"]
  ros2-gateway:
    command: ["ros2-gateway", "--connect", "tcp/router:7447"]
    healthcheck:
      test: ["CMD", "bioimp", "health", "robot", "--connect", "tcp/router:7447"]
  supervisor:
    command:
      [
        "supervisor",
        "--host", "0.0.0.0",
        "--port", "8000",
        "--state-dir", "/var/lib/bioimp",
        "--connect", "tcp/router:7447",
      ]
    healthcheck:
      test:
        [
          "CMD", "bioimp", "health", "supervisor",
          "--http", "http://127.0.0.1:8000/api/v1/healthz",
          "--connect", "tcp/router:7447",
        ]
  recorder:
    command:
      - exec bioimp record --out "/recordings/bioimp-$$(date -u +%Y%m%dT%H%M%SZ).mcap" --connect tcp/router:7447
    healthcheck:
      test: ["CMD", "bioimp", "health", "recorder", "--connect", "tcp/router:7447"]
