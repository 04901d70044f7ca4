# mrmap as deployed on real robots: one Zenoh router per host.
#
#   docker compose -f deploy/docker-compose.yml up --build
#
# Hosts: the fleet host (fleet router + center) and three robot hosts (robot router + sim-robot
# driver + agent). A "host" is a group of containers sharing one network namespace: the
# driver and agent use `network_mode: service:robotN-router`, so they reach their router on
# 127.0.0.1 and a cut of the `wireless` network separates a robot from the fleet but never
# from its own sensors. The robot routers connect to the fleet router by name. Each driver
# runs its own copy of the world with only its own body in it: robots do not see each
# other's bodies in this mode. The map (map.pgm/.yaml/.png, tiles) lands in the `map` volume,
# each agent's outputs in its robot's own volume.
# Secure by default: the one-shot `certs` service writes the fleet CA and one identity per
# robot, the center and the routers into the `certs` volume (kept across restarts), and
# every process runs with `--secure /certs`: TLS links only, mutual TLS, the routers' access
# control generated from the fleet (a robot writes only under its own id). Each host mounts
# only its own folder of it (`hosts/fleet`, `hosts/rN`: ca.pem, fleet.json and that host's
# keys; a robot host's router is `rN-router`, never the fleet router's key; volume subpaths
# need Docker Compose 2.23 / Engine 26). On a single
# trusted host, drop the `--secure /certs` arguments and use tcp/ endpoints instead.
# deploy/netns/ runs the same topology without Docker (`mrmap faults`), one network
# namespace per host. Every client waits for its host's router to be healthy (it accepts
# TCP on 7447) and restarts on failure; a client started early also waits and retries by
# itself. zenoh-client.json5 beside this file is a sample --zenoh-config for a robot host's
# clients.
name: mrmap

services:
  certs:
    image: mrmap:latest
    network_mode: "none"
    volumes: ["certs:/certs"]
    # a new robot: add it here and restart the routers (their rules are fixed at start)
    command: ["mrmap", "certs", "--out", "/certs", "--robots", "r0,r1,r2",
              "--hosts", "fleet-router", "--keep-existing"]

  fleet-router:
    build:
      context: ..
      dockerfile: deploy/Dockerfile
    image: mrmap:latest
    volumes: [{type: volume, source: certs, target: /certs, read_only: true,
               volume: {subpath: "hosts/fleet"}}]
    depends_on:
      certs:
        condition: service_completed_successfully
    networks: ["wireless"]
    healthcheck:
      test: ["CMD", "python", "-c",
             "import socket; socket.create_connection(('127.0.0.1', 7447), 1)"]
      interval: 2s
      timeout: 2s
      retries: 30
    command: ["mrmap", "router", "--listen", "tls/0.0.0.0:7447", "--secure", "/certs"]

  center:
    image: mrmap:latest
    network_mode: "service:fleet-router"
    depends_on:
      fleet-router:
        condition: service_healthy
    restart: on-failure
    volumes: ["map:/data",
              {type: volume, source: certs, target: /certs, read_only: true,
               volume: {subpath: "hosts/fleet"}}]
    configs: ["center_toml"]
    stop_signal: SIGTERM
    stop_grace_period: 30s
    # a client of its host's router
    command: ["mrmap", "center", "--config", "/center_toml", "--out", "/data",
              "--mode", "client", "--connect", "tls/127.0.0.1:7447",
              "--secure", "/certs"]

  robot0-router:
    image: mrmap:latest
    volumes: [{type: volume, source: certs, target: /certs, read_only: true,
               volume: {subpath: "hosts/r0"}}]
    depends_on:
      fleet-router:
        condition: service_healthy
    restart: on-failure
    networks: ["wireless"]
    healthcheck:
      test: ["CMD", "python", "-c",
             "import socket; socket.create_connection(('127.0.0.1', 7447), 1)"]
      interval: 2s
      timeout: 2s
      retries: 30
    command: ["mrmap", "router", "--listen", "tls/127.0.0.1:7447",
              "--connect", "tls/fleet-router:7447", "--secure", "/certs",
              "--identity", "r0-router"]

  robot0-driver:
    image: mrmap:latest
    network_mode: "service:robot0-router"
    volumes: [{type: volume, source: certs, target: /certs, read_only: true,
               volume: {subpath: "hosts/r0"}}]
    depends_on:
      robot0-router:
        condition: service_healthy
    restart: on-failure
    command: ["mrmap", "sim-robot", "--robot", "r0", "--world", "office_maze",
              "--fleet-size", "3", "--seed", "0", "--duration", "0",
              "--mode", "client", "--connect", "tls/127.0.0.1:7447", "--secure", "/certs"]

  robot0-agent:
    image: mrmap:latest
    network_mode: "service:robot0-router"
    depends_on:
      robot0-router:
        condition: service_healthy
      robot0-driver:
        condition: service_started
    restart: on-failure
    volumes: ["robot0-data:/var/lib/mrmap",
              {type: volume, source: certs, target: /certs, read_only: true,
               volume: {subpath: "hosts/r0"}}]
    # the zenoh source needs the known initial pose (office_maze's given robot r0)
    command: ["mrmap", "agent", "--robot", "r0", "--source", "zenoh",
              "--initial-pose", "1.0,14.0,0.0", "--out", "/var/lib/mrmap",
              "--mode", "client", "--connect", "tls/127.0.0.1:7447", "--secure", "/certs"]

  robot1-router:
    image: mrmap:latest
    volumes: [{type: volume, source: certs, target: /certs, read_only: true,
               volume: {subpath: "hosts/r1"}}]
    depends_on:
      fleet-router:
        condition: service_healthy
    restart: on-failure
    networks: ["wireless"]
    healthcheck:
      test: ["CMD", "python", "-c",
             "import socket; socket.create_connection(('127.0.0.1', 7447), 1)"]
      interval: 2s
      timeout: 2s
      retries: 30
    command: ["mrmap", "router", "--listen", "tls/127.0.0.1:7447",
              "--connect", "tls/fleet-router:7447", "--secure", "/certs",
              "--identity", "r1-router"]

  robot1-driver:
    image: mrmap:latest
    network_mode: "service:robot1-router"
    volumes: [{type: volume, source: certs, target: /certs, read_only: true,
               volume: {subpath: "hosts/r1"}}]
    depends_on:
      robot1-router:
        condition: service_healthy
    restart: on-failure
    command: ["mrmap", "sim-robot", "--robot", "r1", "--world", "office_maze",
              "--fleet-size", "3", "--seed", "0", "--duration", "0",
              "--mode", "client", "--connect", "tls/127.0.0.1:7447", "--secure", "/certs"]

  robot1-agent:
    image: mrmap:latest
    network_mode: "service:robot1-router"
    depends_on:
      robot1-router:
        condition: service_healthy
      robot1-driver:
        condition: service_started
    restart: on-failure
    volumes: ["robot1-data:/var/lib/mrmap",
              {type: volume, source: certs, target: /certs, read_only: true,
               volume: {subpath: "hosts/r1"}}]
    # the zenoh source needs the known initial pose (office_maze's given robot r1)
    command: ["mrmap", "agent", "--robot", "r1", "--source", "zenoh",
              "--initial-pose", "19.5,14.5,1.5707963267948966", "--out", "/var/lib/mrmap",
              "--mode", "client", "--connect", "tls/127.0.0.1:7447", "--secure", "/certs"]

  robot2-router:
    image: mrmap:latest
    volumes: [{type: volume, source: certs, target: /certs, read_only: true,
               volume: {subpath: "hosts/r2"}}]
    depends_on:
      fleet-router:
        condition: service_healthy
    restart: on-failure
    networks: ["wireless"]
    healthcheck:
      test: ["CMD", "python", "-c",
             "import socket; socket.create_connection(('127.0.0.1', 7447), 1)"]
      interval: 2s
      timeout: 2s
      retries: 30
    command: ["mrmap", "router", "--listen", "tls/127.0.0.1:7447",
              "--connect", "tls/fleet-router:7447", "--secure", "/certs",
              "--identity", "r2-router"]

  robot2-driver:
    image: mrmap:latest
    network_mode: "service:robot2-router"
    volumes: [{type: volume, source: certs, target: /certs, read_only: true,
               volume: {subpath: "hosts/r2"}}]
    depends_on:
      robot2-router:
        condition: service_healthy
    restart: on-failure
    command: ["mrmap", "sim-robot", "--robot", "r2", "--world", "office_maze",
              "--fleet-size", "3", "--seed", "0", "--duration", "0",
              "--mode", "client", "--connect", "tls/127.0.0.1:7447", "--secure", "/certs"]

  robot2-agent:
    image: mrmap:latest
    network_mode: "service:robot2-router"
    depends_on:
      robot2-router:
        condition: service_healthy
      robot2-driver:
        condition: service_started
    restart: on-failure
    volumes: ["robot2-data:/var/lib/mrmap",
              {type: volume, source: certs, target: /certs, read_only: true,
               volume: {subpath: "hosts/r2"}}]
    # the zenoh source needs the known initial pose (office_maze's given robot r2)
    command: ["mrmap", "agent", "--robot", "r2", "--source", "zenoh",
              "--initial-pose", "37.0,14.0,3.141592653589793", "--out", "/var/lib/mrmap",
              "--mode", "client", "--connect", "tls/127.0.0.1:7447", "--secure", "/certs"]

networks:
  wireless:
    driver: bridge

volumes:
  certs:
  map:
  robot0-data:
  robot1-data:
  robot2-data:

configs:
  center_toml:
    content: |
      fleet = "default"
      save_period_s = 10.0
      max_registration_bytes = 98304

      [[robots]]
      id = "r0"
      initial_pose = [1.0, 14.0, 0.0]

      [[robots]]
      id = "r1"
      initial_pose = [19.5, 14.5, 1.5707963267948966]

      [[robots]]
      id = "r2"
      initial_pose = [37.0, 14.0, 3.141592653589793]
