"""The docker-compose stack: the file parses, and every service's command exists in the image.

No Docker engine runs here, so the compose file is checked with the Compose binary that the
PyPI wheel ``compose-go`` bundles (its ``bin/docker-compose`` wrapper always exits 0, so the
binary is called directly).
"""

import importlib.metadata
import json
import os
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
COMPOSE_FILE = ROOT / "docker-compose.yml"


def compose_binary() -> pathlib.Path:
    import compose  # the compose-go wheel

    return pathlib.Path(compose.__file__).parent / "docker-compose"


def compose(*args, env=None):
    full_env = {"PATH": os.environ.get("PATH", ""), "HOME": os.environ.get("HOME", "/tmp")}
    full_env.update(env or {})
    return subprocess.run([str(compose_binary()), "-f", str(COMPOSE_FILE), *args], capture_output=True,
                          text=True, env=full_env, timeout=60)


@pytest.fixture(scope="module")
def config(tmp_path_factory):
    key = tmp_path_factory.mktemp("secrets") / "signing.pem"
    key.write_text("placeholder: the file only has to exist for the config to resolve\n")
    out = compose("config", "--format", "json", env={"POSTGRES_PASSWORD": "test", "MAGCAL_SIGNING_KEY_PATH": str(key)})
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_compose_file_parses(config):
    assert set(config["services"]) == {"postgres", "prefect-server", "worker", "api"}


def test_missing_database_password_is_refused():
    out = compose("config", "-q")
    assert out.returncode == 1
    assert "POSTGRES_PASSWORD" in out.stderr


def test_services_have_health_checks_and_restart_policies(config):
    for name, service in config["services"].items():
        assert service.get("restart") == "unless-stopped", name
        assert "healthcheck" in service, name


def test_worker_can_be_scaled(config):
    worker = config["services"]["worker"]
    assert "container_name" not in worker and not worker.get("ports")


def test_store_volume_shared_by_api_and_worker(config):
    def targets(service):
        return {v["source"]: v["target"] for v in config["services"][service].get("volumes", [])}

    assert targets("api").get("store") == "/data" and targets("worker").get("store") == "/data"


def test_prefect_uses_postgres(config):
    url = config["services"]["prefect-server"]["environment"]["PREFECT_API_DATABASE_CONNECTION_URL"]
    assert url.startswith("postgresql+asyncpg://") and "@postgres:5432/" in url


def test_no_secret_in_the_image():
    dockerfile = (ROOT / "Dockerfile").read_text().lower()
    assert "password" not in dockerfile.replace("database password comes from the environment", "")
    assert "signing.pem" not in dockerfile


def test_every_service_command_exists_in_the_image(config):
    scripts = {ep.name for ep in importlib.metadata.entry_points(group="console_scripts")}
    for name, service in config["services"].items():
        if "build" not in service and not service.get("image", "").startswith("magcal"):
            continue  # third-party images (postgres) bring their own command
        command = service["command"]
        assert command[0] in scripts, f"{name}: {command[0]} is not a console script of the image"
        # The command line must parse: run it with --help.
        exe = pathlib.Path(sys.executable).parent / command[0]
        args = [a for a in command[1:] if not a.startswith("-") and not a[0].isdigit() and a != "0.0.0.0"]
        out = subprocess.run([str(exe), *args[:2], "--help"], capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, f"{name}: {' '.join(command)} --help failed: {out.stderr[-400:]}"


def test_the_image_copies_every_package():
    import tomllib
    include = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]["include"]
    packages = {pattern.rstrip("*") for pattern in include}
    dockerfile = (ROOT / "Dockerfile").read_text()
    missing = [p for p in sorted(packages) if f"COPY {p} ./{p}" not in dockerfile]
    assert not missing, f"the Dockerfile does not copy {missing}: the image would lack them"
