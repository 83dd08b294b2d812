# Overlay: the sharded deployment (docker-compose.shards.yml) behind the TLS + user/password
# router (docker-compose.secure.yml; docs/deployment.md, "Sharded deployment"). Run all four
# files, in this order:
#   docker compose -f docker/docker-compose.yml -f docker/docker-compose.secure.yml \
#     -f docker/docker-compose.shards.yml -f docker/docker-compose.shards.secure.yml up --build
# The shards `extends` the base file's `service`, so they inherit none of the secure overlay's
# settings: without this file they would connect to the router over plain tcp with no user.
# This file comes last because it adds to the shards that docker-compose.shards.yml defines.
# The API instance (`service`) keeps the secure overlay's user rfidloc-service; each shard
# gets its own Zenoh user, in the router's `services` ACL subject like rfidloc-service:
#   shard-robots  user rfidloc-shard-robots  secrets/zenoh-shard-robots.json5
#   shard-dock    user rfidloc-shard-dock    secrets/zenoh-shard-dock.json5
# Besides the secure overlay's files it needs, next to this file and never committed:
#   secrets/zenoh-shard-robots.json5   (zenoh-client-shard-robots.json5 with your password)
#   secrets/zenoh-shard-dock.json5     (zenoh-client-shard-dock.json5 with your password)
# and both users' lines in secrets/zenoh-users.txt. The images run as uid 10001: that uid
# must be able to read these files.
services:
  shard-robots:
    environment:
      - RFIDLOC_ZENOH_CONFIG=/etc/rfidloc/zenoh.json5  # wins over RFIDLOC_ZENOH_MODE/_CONNECT
    volumes:
      - ./certs/ca.pem:/etc/rfidloc/certs/ca.pem:ro
    secrets:
      - source: zenoh-shard-robots
        target: /etc/rfidloc/zenoh.json5

  shard-dock:
    environment:
      - RFIDLOC_ZENOH_CONFIG=/etc/rfidloc/zenoh.json5  # wins over RFIDLOC_ZENOH_MODE/_CONNECT
    volumes:
      - ./certs/ca.pem:/etc/rfidloc/certs/ca.pem:ro
    secrets:
      - source: zenoh-shard-dock
        target: /etc/rfidloc/zenoh.json5

secrets:
  zenoh-shard-robots:
    file: ./secrets/zenoh-shard-robots.json5
  zenoh-shard-dock:
    file: ./secrets/zenoh-shard-dock.json5
