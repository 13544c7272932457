"""Shared runtime: config layering, the Service (session, pub/sub, queries, liveliness, health,
shutdown) and structured logging. Every service uses this; none has its own copy."""

from services.runtime.config import (
    ConfigError,
    RuntimeConfig,
    add_runtime_args,
    build_config,
    default_zenoh,
    isolated_router,
)
from services.runtime.log import RateLimitedLog, setup_logging
from services.runtime.service import QueryError, Service, TypedPublisher, mono_s, now_us

__all__ = [
    "ConfigError",
    "QueryError",
    "RateLimitedLog",
    "RuntimeConfig",
    "Service",
    "TypedPublisher",
    "add_runtime_args",
    "build_config",
    "default_zenoh",
    "isolated_router",
    "mono_s",
    "now_us",
    "setup_logging",
]
