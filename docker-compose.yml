# A fleet deployment: PostgreSQL as Prefect's database and magcal's catalog, the Prefect server, Prefect workers
# that run the pipelines (scale with `docker compose up --scale worker=N`), the API, and one
# shared volume for the store. Configuration comes from the environment (see .env.example);
# no secret is baked into the image.
name: magcal

x-magcal-env: &magcal-env
  MAGCAL_HOME: /data
  MAGCAL_SIGNING_KEY_FILE: /run/secrets/magcal_signing_key
  # The catalog in its own PostgreSQL database (created by scripts/postgres-init); set it empty
  # for the DuckDB file in the store volume.
  MAGCAL_CATALOG_URL: ${MAGCAL_CATALOG_URL-postgresql://prefect:${POSTGRES_PASSWORD}@postgres:5432/magcal}
  MAGCAL_TOLERANCE_NT: ${MAGCAL_TOLERANCE_NT:-20}
  PREFECT_API_URL: http://prefect-server:4200/api
  PREFECT_SERVER_ANALYTICS_ENABLED: "false"
  DO_NOT_TRACK: "1"

services:
  postgres:
    image: postgres:16-bookworm
    restart: unless-stopped
    environment:
      POSTGRES_USER: prefect
      POSTGRES_DB: prefect
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in the environment or .env}
    volumes:
      - prefect-db:/var/lib/postgresql/data
      - ./scripts/postgres-init:/docker-entrypoint-initdb.d:ro
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U prefect -d prefect"]
      interval: 5s
      timeout: 5s
      retries: 12

  prefect-server:
    image: ${MAGCAL_IMAGE:-magcal:latest}
    build: .
    restart: unless-stopped
    command: ["prefect", "server", "start", "--host", "0.0.0.0", "--port", "4200"]
    environment:
      PREFECT_API_DATABASE_CONNECTION_URL: postgresql+asyncpg://prefect:${POSTGRES_PASSWORD}@postgres:5432/prefect
      PREFECT_SERVER_ANALYTICS_ENABLED: "false"
      DO_NOT_TRACK: "1"
    depends_on:
      postgres:
        condition: service_healthy
    ports:
      - "${PREFECT_UI_PORT:-4200}:4200"
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:4200/api/health', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 12
      start_period: 20s

  worker:
    image: ${MAGCAL_IMAGE:-magcal:latest}
    restart: unless-stopped
    command: ["magcal", "worker"]
    environment: *magcal-env
    volumes:
      - store:/data
    secrets:
      - magcal_signing_key
    depends_on:
      prefect-server:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://prefect-server:4200/api/health', timeout=3)"]
      interval: 30s
      timeout: 5s
      retries: 3

  api:
    image: ${MAGCAL_IMAGE:-magcal:latest}
    restart: unless-stopped
    command: ["magcal", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "${MAGCAL_API_WORKERS:-2}"]
    environment: *magcal-env
    volumes:
      - store:/data
    secrets:
      - magcal_signing_key
    ports:
      - "${MAGCAL_API_PORT:-8000}:8000"
    depends_on:
      prefect-server:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 6
      start_period: 10s

volumes:
  store:
  prefect-db:

secrets:
  magcal_signing_key:
    file: ${MAGCAL_SIGNING_KEY_PATH:-./secrets/signing.pem}
