# One image for every service of the stack (compose.yaml gives each its command).
#   make image      (the wheelhouse, a base made with debootstrap when none can be pulled, then this build)
# BASE_IMAGE: any Debian bookworm with Python 3.11 and venv: python:3.11-slim-bookworm where a registry
# answers, else the one docker/make-base-image makes from Debian's packages. Python packages come only
# from docker/wheels/, a wheelhouse built on the host from its own pip configuration (make wheels):
# the build fetches nothing.
ARG BASE_IMAGE=python:3.11-slim-bookworm
FROM ${BASE_IMAGE}

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/flightstack/bin:$PATH MPLCONFIGDIR=/tmp/matplotlib
WORKDIR /app

# Dependencies only (a cached layer while the code changes): every wheel of the wheelhouse.
COPY docker/wheels/ /tmp/wheels/
RUN if ! ls /tmp/wheels/*.whl >/dev/null 2>&1; then \
      echo "docker/wheels/ holds no wheels: run 'make wheels' (or 'make image') first" >&2; exit 1; fi \
 && python3 -m venv /opt/flightstack \
 && pip install --quiet --no-index --find-links /tmp/wheels /tmp/wheels/*.whl \
 && rm -rf /tmp/wheels \
 && useradd --create-home --uid 10001 --user-group flight \
 && mkdir -p /app/flights && chown flight:flight /app/flights

COPY pyproject.toml README.md ./
COPY schemas ./schemas
COPY services ./services
COPY harness ./harness
RUN pip install --quiet --no-index --no-deps --no-build-isolation . && rm -rf build

USER flight
ENTRYPOINT []
CMD ["flightstack", "--help"]
