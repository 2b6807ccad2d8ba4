# hcbf: one robot cell as containers -- a Zenoh router and the four services.
#
#   docker compose build                  # the hcbf image
#   docker compose run --rm certs         # once: the cell's CA + one certificate per identity
#                                         # in ./deploy/certs (or: hcbf certs init deploy/certs
#                                         #  --cell cell0 --host router; chown -R 10001 deploy/certs)
#   docker compose up -d                  # router + perception, controller, safety, robot_bridge
#                                         # (simulated person and simulated FR3: no hardware)
#   docker compose ps                     # health of each service (hcbf health, see below)
#   docker compose logs -f safety
#   docker compose down
#
# Profiles (docs/deploy.md). A profile variant REPLACES the default service: scale that one to
# zero, otherwise two bridges (or two perceptions) publish into the same cell:
#
#   docker compose --profile fr3 up -d --scale robot_bridge=0    # real FR3 (robot_bridge_fr3)
#   docker compose --profile gpu up -d --scale perception=0      # ZED camera (perception_gpu)
#
# Secure by default: the router is the eclipse/zenoh image with the generated config
# deploy/zenoh-router.json5 (`hcbf router --print-config --certs /run/secrets --cell cell0
# --listen tls/0.0.0.0:7447`: TLS, mTLS, the cell's ACL, default deny); every service gets only
# its own certificate and key (plus the CA) as compose secrets under /run/secrets, connects on
# tls/ and presents its identity (its name). Another cell: regenerate that file for it.
#
# Separate hosts: every service only needs to reach the router (tls/7447); copy each host
# only the secrets of the services it runs (deploy/certs/<identity>.{pem,key} + ca.pem). On the router host
# publish the port on the LAN, on the other hosts start only the services that run there and
# point them at the router host (--no-deps: do not start a second router):
#
#   router host:  HCBF_ROUTER_BIND=0.0.0.0 docker compose up -d router safety controller
#   camera host:  HCBF_ROUTER=tls/10.0.0.5:7447 docker compose --profile gpu up -d --no-deps perception_gpu
#   robot PC:     HCBF_ROUTER=tls/10.0.0.5:7447 docker compose --profile fr3 up -d --no-deps robot_bridge_fr3
# (the router's certificate must name that address: hcbf certs init ... --host 10.0.0.5)
#
# Variables read by this file (shell or an .env file next to it):
#   HCBF_CELL          work-cell name, the key prefix hcbf/<cell>/ (default cell0)
#   HCBF_ROUTER        router endpoint the services connect to (default: the router service)
#   HCBF_ROUTER_BIND   host address the router port is published on (default 127.0.0.1: keep
#                      it off the LAN unless the services run on other hosts; mTLS + ACL
#                      guard it either way)
# Inside the containers every setting is an HCBF_<SECTION>__<FIELD> variable (docs/config.md);
# unknown keys inside a known section stop the service at start-up with a clear message.

x-hcbf-service: &hcbf-service
  build: .
  image: hcbf:latest
  init: true                  # tini as PID 1: forwards SIGTERM, reaps healthcheck processes
  restart: unless-stopped
  depends_on:
    - router                  # start order only: services wait for the router and reconnect
  stop_signal: SIGTERM        # services leave their loop and close the bus on SIGTERM
  stop_grace_period: 5s
  volumes:
    - hcbf-out:/data/out      # recordings and other outputs (working directory is /data)

x-healthcheck-timing: &healthcheck-timing
  interval: 10s
  timeout: 5s                 # hcbf health gives up after its own --timeout (2 s)
  retries: 3
  start_period: 30s           # first start: imports (pinocchio, zenoh) and model building

services:
  router:
    # The official Zenoh router, the same version as the eclipse-zenoh Python package the
    # services use (tests/unit/test_compose.py checks the tag against the installed package).
    image: eclipse/zenoh:1.10.2
    restart: unless-stopped
    # Listen endpoint (tls/0.0.0.0:7447), no multicast scouting, lease 1 s, mTLS with the
    # secrets below and the cell's ACL: all in the generated config (tests/unit/test_certs_acl.py
    # checks it equals `hcbf router --print-config`).
    command:
      - --config=/etc/zenoh/hcbf-router.json5
      - --rest-http-port=127.0.0.1:8000      # REST/admin API for the healthcheck only, not published
    volumes:
      - ./deploy/zenoh-router.json5:/etc/zenoh/hcbf-router.json5:ro
    secrets:
      - {source: ca, target: ca.pem}
      - {source: router_cert, target: router.pem}
      - {source: router_key, target: router.key}
    ports:
      - "${HCBF_ROUTER_BIND:-127.0.0.1}:7447:7447/tcp"
    healthcheck:
      # The image is Alpine-based (busybox wget); the check asks the router's own REST API.
      # If an image lacks wget, delete this block: every service's healthcheck below also
      # fails when the router is unreachable (hcbf health queries through it).
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:8000/@/*/router"]
      <<: *healthcheck-timing
      start_period: 5s
    stop_grace_period: 5s

  perception:
    <<: *hcbf-service
    command: ["perception"]
    environment:
      HCBF_BUS__CONNECT: '["${HCBF_ROUTER:-tls/router:7447}"]'
      HCBF_BUS__CELL: ${HCBF_CELL:-cell0}
      HCBF_BUS__CERTS: /run/secrets
      HCBF_BUS__IDENTITY: perception
    secrets:
      - {source: ca, target: ca.pem}
      - {source: perception_cert, target: perception.pem}
      - {source: perception_key, target: perception.key}
    healthcheck:
      test: ["CMD", "hcbf", "health", "--service", "perception", "--connect", "${HCBF_ROUTER:-tls/router:7447}"]
      <<: *healthcheck-timing

  # ZED 2i camera host: the perception service with the GPU (NVIDIA container toolkit) and the
  # camera's USB bus. Replaces `perception` (--scale perception=0). Needs the "zed" source of
  # services/perception (not implemented yet: the service refuses to start and says so) and
  # the ZED SDK (pyzed), which is not on PyPI and is not in this image (docs/deploy.md).
  perception_gpu:
    <<: *hcbf-service
    profiles: ["gpu"]
    command: ["perception"]
    environment:
      HCBF_BUS__CONNECT: '["${HCBF_ROUTER:-tls/router:7447}"]'
      HCBF_BUS__CELL: ${HCBF_CELL:-cell0}
      HCBF_SOURCE: zed
      HCBF_BUS__CERTS: /run/secrets
      HCBF_BUS__IDENTITY: perception
    devices:
      - /dev/bus/usb:/dev/bus/usb            # the ZED 2i is a USB 3 camera
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]
    secrets:
      - {source: ca, target: ca.pem}
      - {source: perception_cert, target: perception.pem}
      - {source: perception_key, target: perception.key}
    healthcheck:
      test: ["CMD", "hcbf", "health", "--service", "perception", "--connect", "${HCBF_ROUTER:-tls/router:7447}"]
      <<: *healthcheck-timing

  controller:
    <<: *hcbf-service
    command: ["controller"]
    environment:
      HCBF_BUS__CONNECT: '["${HCBF_ROUTER:-tls/router:7447}"]'
      HCBF_BUS__CELL: ${HCBF_CELL:-cell0}
      HCBF_BUS__CERTS: /run/secrets
      HCBF_BUS__IDENTITY: controller
    secrets:
      - {source: ca, target: ca.pem}
      - {source: controller_cert, target: controller.pem}
      - {source: controller_key, target: controller.key}
    healthcheck:
      test: ["CMD", "hcbf", "health", "--service", "controller", "--connect", "${HCBF_ROUTER:-tls/router:7447}"]
      <<: *healthcheck-timing

  safety:
    <<: *hcbf-service
    command: ["safety"]
    environment:
      HCBF_BUS__CONNECT: '["${HCBF_ROUTER:-tls/router:7447}"]'
      HCBF_BUS__CELL: ${HCBF_CELL:-cell0}
      HCBF_BUS__CERTS: /run/secrets
      HCBF_BUS__IDENTITY: safety
    secrets:
      - {source: ca, target: ca.pem}
      - {source: safety_cert, target: safety.pem}
      - {source: safety_key, target: safety.key}
    healthcheck:
      test: ["CMD", "hcbf", "health", "--service", "safety", "--connect", "${HCBF_ROUTER:-tls/router:7447}"]
      <<: *healthcheck-timing

  # The simulated FR3 (kinematic arm): the default, no hardware.
  robot_bridge:
    <<: *hcbf-service
    command: ["robot_bridge"]
    stop_grace_period: 10s                   # time to ramp the arm down to zero velocity
    environment:
      HCBF_BUS__CONNECT: '["${HCBF_ROUTER:-tls/router:7447}"]'
      HCBF_BUS__CELL: ${HCBF_CELL:-cell0}
      HCBF_BACKEND: sim
      HCBF_BUS__CERTS: /run/secrets
      HCBF_BUS__IDENTITY: robot_bridge
    secrets:
      - {source: ca, target: ca.pem}
      - {source: robot_bridge_cert, target: robot_bridge.pem}
      - {source: robot_bridge_key, target: robot_bridge.key}
    healthcheck:
      test: ["CMD", "hcbf", "health", "--service", "robot_bridge", "--connect", "${HCBF_ROUTER:-tls/router:7447}"]
      <<: *healthcheck-timing

  # The real FR3 through libfranka's FCI (1 kHz UDP to the robot controller). Replaces
  # `robot_bridge` (--scale robot_bridge=0). Host network as Franka recommends (no NAT/bridge
  # jitter on the FCI link); the router is then reached through its published port. Realtime:
  # rtprio lets the unprivileged service user use SCHED_FIFO (libfranka's realtime mode),
  # memlock lets it lock its memory; SYS_NICE only matters if run as root. The host needs a
  # PREEMPT_RT kernel and the CPU governor on "performance" (docs/deploy.md).
  robot_bridge_fr3:
    <<: *hcbf-service
    profiles: ["fr3"]
    command: ["robot_bridge"]
    network_mode: host
    # Not restarted automatically: after a crash or a robot error a person decides when the
    # real arm may move again (`docker compose --profile fr3 start robot_bridge_fr3`).
    restart: "no"
    stop_grace_period: 10s
    cap_add:
      - SYS_NICE
    ulimits:
      rtprio: 99
      memlock:
        soft: -1
        hard: -1
    environment:
      HCBF_BUS__CONNECT: '["${HCBF_ROUTER:-tls/127.0.0.1:7447}"]'
      HCBF_BUS__CELL: ${HCBF_CELL:-cell0}
      # franky (default) or pylibfranka; the image needs the matching extra (docs/deploy.md).
      HCBF_BACKEND: ${HCBF_FR3_BACKEND:-franky}
      HCBF_ROBOT_IP: ${HCBF_ROBOT_IP:-172.16.0.2}
      HCBF_BUS__CERTS: /run/secrets
      HCBF_BUS__IDENTITY: robot_bridge
    secrets:
      - {source: ca, target: ca.pem}
      - {source: robot_bridge_cert, target: robot_bridge.pem}
      - {source: robot_bridge_key, target: robot_bridge.key}
    healthcheck:
      test: ["CMD", "hcbf", "health", "--service", "robot_bridge", "--connect", "${HCBF_ROUTER:-tls/127.0.0.1:7447}"]
      <<: *healthcheck-timing

  # The monitor: shows the cell in rerun and, by default, records it to the output volume
  # (/data/out/monitor-<UTC start time>.rrd; open it with `rerun monitor-....rrd`, or stream
  # to a viewer elsewhere with HCBF_VIEWER=rerun+http://<viewer host>:9876/proxy). Read-only
  # on the bus and niced: it drops (counted) rather than slow the control path.
  # It starts with the real-hardware profiles (a session with a real person or arm is worth
  # keeping) and, in simulation, with its own profile: docker compose --profile monitor up -d
  # It runs the image the services above build (hcbf:latest, no build of its own: one image
  # for the whole cell), so it is not one of the four services the compose checks expect.
  monitor:
    image: hcbf:latest
    pull_policy: never                       # built locally by the services above, never pulled
    profiles: ["monitor", "gpu", "fr3"]
    command: ["monitor"]
    init: true
    restart: unless-stopped
    depends_on:
      - router
    stop_signal: SIGTERM                     # flushes and closes the .rrd file
    stop_grace_period: 15s
    volumes:
      - hcbf-out:/data/out
    environment:
      HCBF_BUS__CONNECT: '["${HCBF_ROUTER:-tls/router:7447}"]'
      HCBF_BUS__CELL: ${HCBF_CELL:-cell0}
      HCBF_SAVE: /data/out/monitor-{time}.rrd    # "{time}": UTC start time, restarts never overwrite
      HCBF_VIEWER: ${HCBF_VIEWER:-}
      HCBF_BUS__CERTS: /run/secrets
      HCBF_BUS__IDENTITY: monitor
    secrets:
      - {source: ca, target: ca.pem}
      - {source: monitor_cert, target: monitor.pem}
      - {source: monitor_key, target: monitor.key}
    healthcheck:
      test: ["CMD", "hcbf", "health", "--service", "monitor", "--connect", "${HCBF_ROUTER:-tls/router:7447}"]
      <<: *healthcheck-timing

  # One-shot: the cell's CA and one certificate + key per identity into ./deploy/certs (the
  # secrets above), then hands them to the image's service user (uid 10001; keys stay 0600).
  # Refuses to overwrite an existing CA: rotate with `hcbf certs rotate`, see docs/deploy.md.
  certs:
    image: hcbf:latest
    pull_policy: never
    profiles: ["certs"]
    user: root
    entrypoint: ["sh", "-c"]
    command: ["hcbf certs init /certs --cell ${HCBF_CELL:-cell0} --host router && chown -R 10001:10001 /certs"]
    volumes:
      - ./deploy/certs:/certs

# Each service mounts only its own identity's files (plus the CA) from here.
secrets:
  ca: {file: ./deploy/certs/ca.pem}
  router_cert: {file: ./deploy/certs/router.pem}
  router_key: {file: ./deploy/certs/router.key}
  perception_cert: {file: ./deploy/certs/perception.pem}
  perception_key: {file: ./deploy/certs/perception.key}
  controller_cert: {file: ./deploy/certs/controller.pem}
  controller_key: {file: ./deploy/certs/controller.key}
  safety_cert: {file: ./deploy/certs/safety.pem}
  safety_key: {file: ./deploy/certs/safety.key}
  robot_bridge_cert: {file: ./deploy/certs/robot_bridge.pem}
  robot_bridge_key: {file: ./deploy/certs/robot_bridge.key}
  monitor_cert: {file: ./deploy/certs/monitor.pem}
  monitor_key: {file: ./deploy/certs/monitor.key}

volumes:
  hcbf-out:
