-- Run once by the postgres image on a new data volume (/docker-entrypoint-initdb.d): the magcal
-- catalog gets its own database beside Prefect's. On a volume made before this file existed,
-- run it by hand: docker compose exec postgres psql -U prefect -c 'CREATE DATABASE magcal'
CREATE DATABASE magcal;
