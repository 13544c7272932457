# One image for every service of the stack. The dependency layer is built from pyproject.toml
# alone, so it stays cached while the code changes.
FROM python:3.11.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /app

# Dependencies only (cached layer): install the project's requirements with a stub package.
COPY pyproject.toml README.md ./
RUN mkdir -p schemas services \
 && touch schemas/__init__.py services/__init__.py \
 && pip install . \
 && pip uninstall -y flightstack \
 && rm -rf schemas services

COPY schemas ./schemas
COPY services ./services
RUN pip install --no-deps . \
 && useradd --create-home --uid 10001 flight \
 && mkdir -p /app/flights && chown flight /app/flights

USER flight
# compose.yaml gives each service its command, e.g. ["flightstack", "sim", "--instance", "0"].
ENTRYPOINT []
CMD ["flightstack", "--help"]
