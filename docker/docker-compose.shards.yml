# Overlay: the service sharded by reader (docs/deployment.md, "Sharded deployment"). Run it
# on top of the base file:
#   docker compose -f docker/docker-compose.yml -f docker/docker-compose.shards.yml up --build
#   open http://localhost:8000/        (the API instance: the whole site)
# Behind the TLS + user/password router (docker-compose.secure.yml) add
# docker-compose.shards.secure.yml as well: see its header for the order of the four files.
# Three `rfidloc serve` instances on the same image, each with its own SQLite volume and the
# same site file, each a Zenoh client of the router (explicit endpoint, multicast off):
#   service       the API instance (RFIDLOC_SHARD_READERS=[]): estimates nothing; with
#                 RFIDLOC_MIRROR_POSES it keeps, serves (REST, WebSocket, map) and stores the
#                 poses the shards publish, so port 8000 answers for the whole site.
#   shard-robots  the estimators fed by the robots' readers (hf-a-readers, hf-b-readers,
#                 uhf-c-reader): agv-a and agv-b (HF MCL), scout's tags (UHF tag filters).
#   shard-dock    the estimators fed by the fixed dock-reader: the map matchers of the objects.
# The shards publish no host port; their REST API and /metrics stay reachable inside the
# compose network (http://shard-robots:8000/metrics, http://shard-dock:8000/metrics).
# Behind a router every shard receives every reads/odom key (it subscribes to rfid/v1/**)
# and leaves the other shard's readers' and robots' keys unread in the Zenoh callback; a
# misdirected POST /reads is refused and counted (rfidloc_dropped_total{reason="other_instance"}).
# Actions and particles of an entity go to the shard estimating it (the others answer 421).
services:
  service:
    environment:
      - RFIDLOC_INSTANCE=rfidloc-api
      - RFIDLOC_SHARD_READERS=[]
      - RFIDLOC_MIRROR_POSES=true

  shard-robots:
    extends:
      file: docker-compose.yml
      service: service
    environment:
      - RFIDLOC_INSTANCE=rfidloc-shard-robots
      - RFIDLOC_SHARD_READERS=["hf-*","uhf-*"]
    volumes:
      - rfidloc-shard-robots:/data  # same path, its own volume
    ports: !reset []

  shard-dock:
    extends:
      file: docker-compose.yml
      service: service
    environment:
      - RFIDLOC_INSTANCE=rfidloc-shard-dock
      - RFIDLOC_SHARD_READERS=["dock-*"]
    volumes:
      - rfidloc-shard-dock:/data  # same path, its own volume
    ports: !reset []

  emulators:
    depends_on:
      - shard-robots
      - shard-dock

volumes:
  rfidloc-shard-robots:
  rfidloc-shard-dock:
