"""The vehicle side of magcal (issue 10): fetch, verify, cache and apply coefficient documents.

``vehicle.client`` polls the API, verifies the Ed25519 signature and caches the document
atomically; ``vehicle.apply`` applies a document to raw readings (docs/coefficient-document.md); ``c/magcal_apply.h``
does the same in dependency-free C99 for firmware. This package runs on a vehicle's companion
computer and may import only the standard library and ``cryptography`` — never the rest of
magcal (the test vectors are made by ``tests/vehicle/make_vectors.py`` on a workstation).
"""

# ``vehicle.apply`` the module is not shadowed by its function of the same name: import that
# as ``from vehicle.apply import apply``.
from vehicle.apply import (MODELS, Coefficients, DocumentError, Output, UnknownModelError, coefficients_of,
                           field_nT, heading_deg, heading_mag_deg)

__all__ = ["MODELS", "Coefficients", "DocumentError", "Output", "UnknownModelError", "coefficients_of",
           "field_nT", "heading_deg", "heading_mag_deg"]
