# The project image: the magcal package with every runtime dependency. One image serves the
# API (`magcal serve`), the Prefect worker (`magcal worker`) and the Prefect server itself
# (`prefect server start`, which ships with the prefect dependency).
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PREFECT_SERVER_ANALYTICS_ENABLED=false \
    DO_NOT_TRACK=1 \
    MAGCAL_HOME=/data

WORKDIR /app
COPY pyproject.toml constraints.txt README.md ./
COPY calibration ./calibration
COPY config ./config
COPY storage ./storage
COPY fleet ./fleet
COPY pipelines ./pipelines
COPY services ./services
COPY reports ./reports
COPY vehicle ./vehicle
RUN pip install -c constraints.txt . \
    && useradd --create-home --uid 10001 magcal \
    && mkdir -p /data && chown magcal /data

USER magcal
VOLUME ["/data"]
EXPOSE 8000
# No secrets here: tokens live in the store, the signing key is mounted as a secret file and
# the database password comes from the environment at run time.
CMD ["magcal", "serve", "--host", "0.0.0.0", "--port", "8000"]
