"""The vehicle side of magcal (issue 10): fetch, verify, cache and apply coefficient documents.

``vehicle.client`` polls the API, verifies the Ed25519 signature and caches the document
atomically; ``vehicle.apply`` applies a document to raw readings (SPEC §11); ``c/magcal_apply.h``
does the same in dependency-free C99 for firmware. This package runs on a vehicle's companion
computer and may import only the standard library and ``cryptography`` — never the rest of
magcal (``make_vectors`` is the one exception: it is run on a workstation).
"""

from vehicle.apply import (MODELS, Coefficients, DocumentError, Output, UnknownModelError, apply,
                           coefficients_of, field_nT, heading_deg, heading_mag_deg)

__all__ = ["MODELS", "Coefficients", "DocumentError", "Output", "UnknownModelError", "apply", "coefficients_of",
           "field_nT", "heading_deg", "heading_mag_deg"]
