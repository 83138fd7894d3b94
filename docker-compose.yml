# A hall's server: the API and the analysis workers share one data volume
# (spinscope.db + sessions/). SQLite in WAL mode needs them on one host, which
# compose gives. Set SPINSCOPE_ADMIN_PASSWORD in the environment or an .env file.
#   docker compose up -d        → http://localhost:8000/ (API docs: /api/docs)
x-spinscope-env: &env
  SPINSCOPE_DATA: /data
  SPINSCOPE_CAMERA: ${SPINSCOPE_CAMERA:-simulated}
  SPINSCOPE_DETECTOR: ${SPINSCOPE_DETECTOR:-learned}
  SPINSCOPE_KEEP_FRAMES: ${SPINSCOPE_KEEP_FRAMES:-crops}
  SPINSCOPE_MAX_ATTEMPTS: ${SPINSCOPE_MAX_ATTEMPTS:-3}
  SPINSCOPE_LEASE_S: ${SPINSCOPE_LEASE_S:-60}

services:
  api:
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
    healthcheck:
      test: ["CMD", "python", "-c",
             "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=3)"]
      interval: 15s
      timeout: 5s
      retries: 5
      start_period: 20s
    restart: unless-stopped

  worker:
    image: spinscope:latest
    command: ["spinscope", "worker", "--workers", "${SPINSCOPE_WORKERS:-2}"]
    environment: *env
    volumes:
      - spinscope-data:/data
    depends_on:
      api:
        condition: service_healthy
    restart: unless-stopped

volumes:
  spinscope-data:
