"""The service's settings, importable by every layer above the numerics (storage, pipelines,
services, bench) without importing Prefect or FastAPI.

May import: calibration (the numerics' own settings types), pydantic-settings, the standard library.
"""

from config.settings import MagcalSettings, get_settings, settings_table

__all__ = ["MagcalSettings", "get_settings", "settings_table"]
