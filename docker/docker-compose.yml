# rfidloc: Zenoh router + localisation service + the warehouse-demo emulators.
#   docker compose -f docker/docker-compose.yml up --build
#   open http://localhost:8000/        (live map)
# Every process except the router runs in Zenoh client mode with an explicit connect
# endpoint and multicast scouting off. Settings are RFIDLOC_* environment variables
# (docs/deployment.md lists them all). Tokens are passed through from your shell or .env:
#   RFIDLOC_API_TOKEN=... RFIDLOC_READ_TOKEN=... RFIDLOC_BUS_KEY=... docker compose ... up
# Both ports are published on the host's loopback only. Without RFIDLOC_API_TOKEN writes are
# open (the service says so loudly at start-up); RFIDLOC_ALLOW_OPEN_NETWORK=true lets it
# listen on the container's network that way. Set the tokens, drop that line and widen the
# port bindings only together (docs/deployment.md, "Securing it").
name: rfidloc

services:
  zenoh:
    image: eclipse/zenoh:1.10.2  # matches the eclipse-zenoh==1.10.2 Python package
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./zenoh-router.json5:/etc/zenoh/router.json5:ro
    ports:
      - "127.0.0.1:7447:7447"  # Zenoh clients: bridges, robots, your own code (tcp/<host>:7447)
    restart: unless-stopped

  service:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: rfidloc:0.1.0
    depends_on:
      - zenoh
    environment:
      - RFIDLOC_HOST=0.0.0.0
      - RFIDLOC_PORT=8000
      - RFIDLOC_DB_PATH=/data/rfidloc.sqlite3
      - RFIDLOC_SITE_FILES=["/app/sites/warehouse.yaml"]
      - RFIDLOC_INSTANCE=rfidloc-1
      - RFIDLOC_ZENOH_MODE=client
      - RFIDLOC_ZENOH_LISTEN=[]
      - RFIDLOC_ZENOH_CONNECT=["tcp/zenoh:7447"]
      - RFIDLOC_WORKERS=2
      - RFIDLOC_SNAPSHOT_INTERVAL_S=30
      - RFIDLOC_API_TOKEN
      - RFIDLOC_READ_TOKEN
      - RFIDLOC_BUS_KEY  # signs the poses on the bus for consumers given it (docs/deployment.md)
      - RFIDLOC_ALLOW_OPEN_NETWORK=true  # the quickstart without tokens (see the header)
    volumes:
      - rfidloc-data:/data
    ports:
      - "127.0.0.1:8000:8000"  # REST /api/v1, WebSocket /api/v1/ws, dashboard /, metrics /metrics
    restart: unless-stopped

  emulators:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: rfidloc:0.1.0
    depends_on:
      - zenoh
      - service
    command: ["rfidloc", "emulate", "warehouse-demo", "--connect", "tcp/zenoh:7447"]
    restart: unless-stopped

volumes:
  rfidloc-data:
