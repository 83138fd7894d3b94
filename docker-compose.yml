# spinscope's servers, in two profiles. Set SPINSCOPE_ADMIN_PASSWORD in the environment or
# an .env file.
#
#   docker compose --profile hall up -d     one hall: the API and its analysis workers on
#                                           one host, SQLite + recordings on one volume
#                                           → http://localhost:8000/ (API docs: /api/docs)
#
#   docker compose --profile club up -d     a club with several tables: PostgreSQL, redis
#                                           (the Dramatiq task engine's broker), the API and
#                                           SPINSCOPE_CLUB_WORKERS analysis workers (default
#                                           2; more: --scale club-worker=4)
#     … --profile club --profile station up -d
#                                           and a simulated capture station feeding it (give
#                                           it the key a coach made: POST /api/stations,
#                                           SPINSCOPE_STATION_KEY)
#
# The club's API and workers share the recordings through the volume club-data; workers
# on other hosts mount the same share (an NFS volume: driver_opts type=nfs) and reach
# postgres and redis over the network. See docs/club.md.
x-spinscope-env: &env
  SPINSCOPE_DATA: /data
  SPINSCOPE_CAMERA: ${SPINSCOPE_CAMERA:-simulated}
  SPINSCOPE_DETECTOR: ${SPINSCOPE_DETECTOR:-learned}
  SPINSCOPE_KEEP_FRAMES: ${SPINSCOPE_KEEP_FRAMES:-crops}
  SPINSCOPE_MAX_ATTEMPTS: ${SPINSCOPE_MAX_ATTEMPTS:-3}
  SPINSCOPE_LEASE_S: ${SPINSCOPE_LEASE_S:-60}
  # The simulated rig's halls, ray-traced once and kept on the volume across restarts.
  SPINSCOPE_HALL_CACHE: /data/cache/halls

x-club-env: &club-env
  <<: *env
  SPINSCOPE_DATABASE_URL: postgresql://spinscope:${SPINSCOPE_DB_PASSWORD:-spinscope}@postgres:5432/spinscope
  SPINSCOPE_TASK_ENGINE: dramatiq
  SPINSCOPE_BROKER_URL: redis://redis:6379/0

x-api-health: &api-health
  test: ["CMD", "python", "-c",
         "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=3)"]
  interval: 15s
  timeout: 5s
  retries: 5
  start_period: 20s

services:
  # -- one hall -------------------------------------------------------------------------
  api:
    profiles: ["hall"]
    build: .
    image: spinscope:latest
    # The API process runs no workers itself: the worker service does.
    command: ["spinscope", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "0"]
    environment:
      <<: *env
      SPINSCOPE_ADMIN_PASSWORD: ${SPINSCOPE_ADMIN_PASSWORD:?set SPINSCOPE_ADMIN_PASSWORD}
    volumes:
      - spinscope-data:/data
    ports:
      - "8000:8000"
    healthcheck: *api-health
    restart: unless-stopped

  worker:
    profiles: ["hall"]
    image: spinscope:latest
    command: ["spinscope", "worker", "--workers", "${SPINSCOPE_WORKERS:-2}"]
    environment: *env
    volumes:
      - spinscope-data:/data
    depends_on:
      api:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "spinscope", "health", "--queue"]
      interval: 30s
      timeout: 10s
      retries: 3
    restart: unless-stopped

  # -- a club: several tables, one database ----------------------------------------------
  postgres:
    profiles: ["club"]
    image: postgres:16
    environment:
      POSTGRES_USER: spinscope
      POSTGRES_PASSWORD: ${SPINSCOPE_DB_PASSWORD:-spinscope}
      POSTGRES_DB: spinscope
    volumes:
      - club-db:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "spinscope", "-d", "spinscope"]
      interval: 5s
      timeout: 5s
      retries: 10
    restart: unless-stopped

  redis:
    profiles: ["club"]
    image: redis:7
    # Jobs must survive a broker restart: append-only file on.
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - club-redis:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 5s
      retries: 10
    restart: unless-stopped

  club-api:
    profiles: ["club"]
    build: .
    image: spinscope:latest
    command: ["spinscope", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "0"]
    environment:
      <<: *club-env
      SPINSCOPE_ADMIN_PASSWORD: ${SPINSCOPE_ADMIN_PASSWORD:?set SPINSCOPE_ADMIN_PASSWORD}
    volumes:
      - club-data:/data
    ports:
      - "8000:8000"
    depends_on:
      postgres:
        condition: service_healthy
      redis:
        condition: service_healthy
    healthcheck: *api-health
    restart: unless-stopped

  club-worker:
    profiles: ["club"]
    image: spinscope:latest
    # One process per container: scale the service for more (each takes one job at a time).
    command: ["spinscope", "worker", "--workers", "1"]
    environment: *club-env
    volumes:
      - club-data:/data
    deploy:
      replicas: ${SPINSCOPE_CLUB_WORKERS:-2}
    depends_on:
      club-api:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "spinscope", "health", "--queue"]
      interval: 30s
      timeout: 10s
      retries: 3
    # A worker killed mid-job loses nothing: after SPINSCOPE_LEASE_S another takes the job.
    stop_grace_period: 2m
    restart: unless-stopped

  station:
    profiles: ["station"]
    image: spinscope:latest
    # In a hall this runs on the computer beside the table's cameras (camera pylon);
    # here a simulated machine fires a ball every 2 s.
    command: ["spinscope", "station", "--server", "http://club-api:8000",
              "--outbox", "/outbox", "--interval-s", "2"]
    environment:
      SPINSCOPE_CAMERA: ${SPINSCOPE_STATION_CAMERA:-simulated}
      SPINSCOPE_STATION_KEY: ${SPINSCOPE_STATION_KEY:-}
    volumes:
      - station-outbox:/outbox
    depends_on:
      club-api:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "spinscope", "health", "--outbox", "/outbox"]
      interval: 30s
      timeout: 5s
      retries: 3
    restart: on-failure

volumes:
  spinscope-data:
  club-data:
  club-db:
  club-redis:
  station-outbox:
