"""Configuration of the whole service, in one place (environment variables ``MAGCAL_*``).

Every setting has a default that runs the embedded set-up (local store, Prefect's ephemeral
backend); a deployment overrides them by environment variables, for example
``MAGCAL_HOME=/data MAGCAL_TOLERANCE_NT=15``. Prefect's own settings keep Prefect's names
(``PREFECT_API_URL`` …) and are read here only to report them.

The calibration numerics never read this module: :meth:`MagcalSettings.calibration_settings`
hands them a plain :class:`calibration.method.CalibrationSettings`.
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from calibration.gates import GateSettings
from calibration.method import MODEL_CHOICES, CalibrationSettings


class MagcalSettings(BaseSettings):
    """All settings, each read from ``MAGCAL_<NAME>`` (case-insensitive)."""

    model_config = SettingsConfigDict(env_prefix="MAGCAL_", extra="ignore")

    # The store
    home: Path = Field(default=Path("magcal-data"), description="Store root: Parquet trials, DuckDB catalog, documents")
    trials_url: str | None = Field(default=None, description="Where trial Parquet files live: a path, file:///…, or s3://bucket/prefix?region=… (pyarrow.fs); default <home>/trials (storage.trial_files)")
    catalog_pool_size: int = Field(default=4, ge=0, le=64, description="PostgreSQL catalog: sessions each process keeps open in its pool; 0 = a new session per call (storage.catalog_pool)")

    # The API
    api_host: str = Field(default="127.0.0.1", description="Address `magcal serve` listens on")
    api_port: int = Field(default=8000, ge=1, le=65535, description="Port `magcal serve` listens on")
    api_workers: int = Field(default=1, ge=1, le=32, description="uvicorn worker processes")
    max_upload_mb: float = Field(default=1024.0, gt=0, description="Largest trial-log upload accepted [MiB]")
    max_header_kb: int = Field(default=64, ge=1, le=1024, description="Largest request line + headers accepted; past it 431 [KiB]")
    max_json_kb: int = Field(default=64, ge=1, le=65536, description="Largest JSON request body accepted; past it 413 [KiB]")
    head_timeout_s: float = Field(default=5.0, gt=0, le=300, description="A request's line and headers must arrive within this of the connection opening (or of the request's first byte on a kept-alive connection); past it 408 and closed (services.limits) [s]")
    max_waiting_connections: int = Field(default=1000, ge=1, le=100000, description="Connections a server process keeps waiting for a request head (unfinished or idle); past it the one waiting longest is closed (services.limits)")
    signing_key_file: Path | None = Field(default=None, description="Ed25519 private key (PEM) that signs published documents; default <home>/keys/signing.pem")
    freshness_ttl_h: float = Field(default=24.0, gt=0, le=8760, description="A signed freshness statement on every coefficients answer (304 included) is valid this long; a vehicle without a newer one says it is not fresh [h]")

    # The calibration
    tolerance_nt: float = Field(default=20.0, gt=0, description="Back-stepping stops when the return-leg step is within this [nT]")
    max_passes: int = Field(default=10, ge=1, le=100, description="Most back-stepping passes")
    gps_delay_s: float = Field(default=2.0, ge=0, le=60, description="GPS course delay [s]")
    estimate_gps_delay: bool = Field(default=False, description="Estimate the GPS delay from the data instead")
    min_excitation: float = Field(default=0.15, ge=0, le=2, description="Smallest per-axis excitation of the spin test [-]")
    models: Literal[MODEL_CHOICES] = Field(default="both", description="Models to fit: both (publish the one that validates better), axis-aligned (the paper's only) or full")  # type: ignore[valid-type]

    # The quality gates
    gate_max_sphere_residual_nt: float = Field(default=400.0, gt=0, description="Spin-test |H| residual after the sphere fit [nT]")
    gate_max_swing_residual_deg: float = Field(default=2.0, gt=0, description="Heading residual after the swing fit [deg]")
    gate_max_heading_rms_deg: float = Field(default=2.0, gt=0, description="Validation heading RMS against GPS course [deg]")
    gate_max_heading_error_deg: float = Field(default=8.0, gt=0, description="Validation largest heading error [deg]")
    gate_max_total_rms_nt: float = Field(default=400.0, gt=0, description="Validation |H| RMS against IGRF [nT]")
    gate_max_validation_step_nt: float = Field(default=100.0, gt=0, description="Validation out-and-back step [nT]")
    gate_require_validation_trial: bool = Field(default=False, description="Refuse to publish without a separate validation trial")
    gate_max_predicted_heading_sigma_deg: float = Field(default=1.0, gt=0, description="Full model: predicted heading sigma from its own uncertainty, worst sector [deg]")
    gate_max_full_outlier_fraction: float = Field(default=0.25, gt=0, description="Full model: share of a block's residuals down-weighted as outliers [-]")

    # Drift checks of published coefficients on mission logs
    drift_max_heading_rms_deg: float = Field(default=3.0, gt=0, description="Mission heading RMS against GPS course that flags drift [deg]")
    drift_max_total_rms_nt: float = Field(default=600.0, gt=0, description="Mission |H| RMS against IGRF that flags drift [nT]")

    # Champion and challenger (issue 17): a new version replaces the published one automatically only if not worse
    champion_tolerance_deg: float = Field(default=0.05, ge=0, le=10, description="A new version that passed its gates is published automatically only if its heading RMS against GPS course is at most this much worse than the published version's on the same data; else it is kept as a candidate [deg]")
    champion_tolerance_nt: float = Field(default=20.0, ge=0, le=10000, description="The same for |H| RMS against IGRF, used where no data set has GPS course [nT]")

    # The inbox watcher
    inbox_settle_s: float = Field(default=10.0, ge=0, le=3600, description="Inbox files are taken once unchanged (size, mtime) this long [s]")

    def resolved_home(self) -> Path:
        return Path(self.home).expanduser().absolute()

    def gate_settings(self) -> GateSettings:
        return GateSettings(
            max_sphere_residual_nT=self.gate_max_sphere_residual_nt,
            max_swing_residual_deg=self.gate_max_swing_residual_deg,
            max_heading_rms_deg=self.gate_max_heading_rms_deg,
            max_heading_error_deg=self.gate_max_heading_error_deg,
            max_total_rms_nT=self.gate_max_total_rms_nt,
            max_validation_step_nT=self.gate_max_validation_step_nt,
            require_validation_trial=self.gate_require_validation_trial,
            max_predicted_heading_sigma_deg=self.gate_max_predicted_heading_sigma_deg,
            max_full_outlier_fraction=self.gate_max_full_outlier_fraction,
        )

    def calibration_settings(self, **overrides) -> CalibrationSettings:
        """The numerics' settings, with per-run overrides (for example ``tolerance_nT=15``)."""
        values = dict(tolerance_nT=self.tolerance_nt, max_passes=self.max_passes, gps_delay_s=self.gps_delay_s,
                      estimate_gps_delay=self.estimate_gps_delay, min_excitation=self.min_excitation,
                      gates=self.gate_settings())
        values.update({k: v for k, v in overrides.items() if v is not None})
        return CalibrationSettings(**values)

    @staticmethod
    def prefect_api_url() -> str | None:
        """The Prefect server in use, or None for Prefect's ephemeral backend."""
        return os.environ.get("PREFECT_API_URL") or None


@lru_cache(maxsize=1)
def _cached() -> MagcalSettings:
    return MagcalSettings()


def get_settings(*, fresh: bool = False) -> MagcalSettings:
    """The process' settings (read once; ``fresh=True`` re-reads the environment)."""
    if fresh:
        _cached.cache_clear()
    return _cached()


def settings_table() -> list[tuple[str, str, str]]:
    """(environment variable, default, description) of every setting, for the README and `magcal config`."""
    rows = []
    for name, field in MagcalSettings.model_fields.items():
        rows.append((f"MAGCAL_{name.upper()}", "" if field.default is None else str(field.default),
                     field.description or ""))
    return rows
