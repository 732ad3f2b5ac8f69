# CPU-only image of qtm-live. Default command: the demo (replay -> labeller -> dashboard).
# It cannot be built on the development machines (no Docker engine there); `make test`
# lints it with hadolint instead.
FROM python:3.11-slim

ENV PIP_NO_CACHE_DIR=1 \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1

# make runs the README's commands; node/npm install three.js for the dashboard.
# Debian's stable point releases are the pin here, not package versions.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends make nodejs npm \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /app
COPY pyproject.toml README.md ./
COPY qtm_live ./qtm_live
COPY server ./server
COPY replay ./replay
COPY configs ./configs
COPY tests/data ./tests/data

# torch's CPU wheel index keeps the image free of CUDA libraries (~5 GB smaller).
RUN pip install --index-url https://download.pytorch.org/whl/cpu "torch>=2.2" \
    && pip install . \
    && npm ci --prefix server/dashboard --no-audit --no-fund

RUN useradd --create-home --uid 10001 qtm
USER 10001

EXPOSE 8765 22223
CMD ["qtm-live", "demo", "--ws-host", "0.0.0.0"]
