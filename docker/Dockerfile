# rfidloc service image: `docker build -f docker/Dockerfile -t rfidloc:0.1.0 .` (repo root).
# The same image runs the service (default command) and the emulators (`rfidloc emulate`).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app
COPY pyproject.toml README.md ./
COPY service ./service
COPY clients ./clients
COPY docker/export_site.py ./docker/export_site.py

RUN pip install . \
 && python docker/export_site.py warehouse-demo /app/sites/warehouse.yaml \
 && useradd --system --uid 10001 --user-group --home-dir /app --no-create-home rfidloc \
 && mkdir -p /data \
 && chown rfidloc:rfidloc /data

USER rfidloc

# Defaults for a container; every setting is RFIDLOC_* (docs/deployment.md).
ENV RFIDLOC_HOST=0.0.0.0 \
    RFIDLOC_PORT=8000 \
    RFIDLOC_DB_PATH=/data/rfidloc.sqlite3

# SQLite (WAL) pose history and estimator snapshots survive container restarts here.
VOLUME ["/data"]
EXPOSE 8000

HEALTHCHECK --interval=10s --timeout=3s --start-period=20s --retries=3 \
  CMD ["python", "-c", "import os, sys, urllib.request; port = os.environ.get('RFIDLOC_PORT', '8000'); sys.exit(0 if urllib.request.urlopen(f'http://127.0.0.1:{port}/api/v1/health', timeout=2).status == 200 else 1)"]

CMD ["rfidloc", "serve"]
