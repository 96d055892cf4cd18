"""RIENet (Shen et al., AAAI 2022): unsupervised learned point cloud registration.

The names below load on first use, so that the network, its losses and the pack trainer import
with torch and numpy alone (the GPU kit); the inference API brings in the rest.
"""

from importlib import import_module

_EXPORTS = {
    "Fitness": "registration.api",
    "PreparedCloud": "registration.api",
    "RegistrationResult": "registration.api",
    "Registrar": "registration.api",
    "Timing": "registration.api",
    "get_registrar": "registration.api",
    "register": "registration.api",
    "RIENetConfig": "registration.config",
    "load_rienet_config": "registration.config",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'registration' has no attribute {name!r}")
    return getattr(import_module(_EXPORTS[name]), name)
