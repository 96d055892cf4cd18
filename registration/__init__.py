"""RIENet (Shen et al., AAAI 2022): unsupervised learned point cloud registration."""

from registration.api import (
    Fitness,
    PreparedCloud,
    RegistrationResult,
    Registrar,
    Timing,
    get_registrar,
    register,
)
from registration.config import RIENetConfig, load_rienet_config

__all__ = [
    "Fitness",
    "PreparedCloud",
    "RIENetConfig",
    "RegistrationResult",
    "Registrar",
    "Timing",
    "get_registrar",
    "load_rienet_config",
    "register",
]
