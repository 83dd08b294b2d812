# Overlay: the Zenoh bus with TLS and user/password authentication (docs/deployment.md,
# "Zenoh user/password authentication"). Run it on top of the base file:
#   docker compose -f docker/docker-compose.yml -f docker/docker-compose.secure.yml up --build
# It configures service and emulators only; for the sharded deployment add
# docker-compose.shards.yml and docker-compose.shards.secure.yml (see the latter's header).
# It needs, next to this file and never committed:
#   certs/ca.pem, certs/router.pem, certs/router-key.pem   (your CA and the router's certificate)
#   secrets/zenoh-users.txt        (the router's dictionary, one user:password a line)
#   secrets/zenoh-service.json5    (zenoh-client-service.json5 with your password)
#   secrets/zenoh-emulator.json5   (zenoh-client-emulator.json5 with your password)
# The service and emulator images run as uid 10001: that uid must be able to read their files.
services:
  zenoh:
    command: ["-c", "/etc/zenoh/router-secure-auth.json5"]
    volumes:
      - ./zenoh-router-secure-auth.json5:/etc/zenoh/router-secure-auth.json5:ro
      - ./certs:/etc/zenoh/certs:ro
    secrets:
      - source: zenoh-users
        target: /etc/zenoh/secrets/users.txt

  service:
    environment:
      - RFIDLOC_ZENOH_CONFIG=/etc/rfidloc/zenoh.json5  # wins over RFIDLOC_ZENOH_MODE/_CONNECT
    volumes:
      - ./certs/ca.pem:/etc/rfidloc/certs/ca.pem:ro
    secrets:
      - source: zenoh-service
        target: /etc/rfidloc/zenoh.json5

  emulators:
    command: ["rfidloc", "emulate", "warehouse-demo", "--zenoh-config", "/etc/rfidloc/zenoh.json5"]
    volumes:
      - ./certs/ca.pem:/etc/rfidloc/certs/ca.pem:ro
    secrets:
      - source: zenoh-emulator
        target: /etc/rfidloc/zenoh.json5

secrets:
  zenoh-users:
    file: ./secrets/zenoh-users.txt
  zenoh-service:
    file: ./secrets/zenoh-service.json5
  zenoh-emulator:
    file: ./secrets/zenoh-emulator.json5
