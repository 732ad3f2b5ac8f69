# CPU-only image running the qtm-live demo (replay -> labeller -> dashboard).
# Not buildable on the development machines (no Docker engine); kept short and standard.
FROM python:3.11-slim
ENV PIP_NO_CACHE_DIR=1 PYTHONUNBUFFERED=1
RUN apt-get update && apt-get install -y --no-install-recommends nodejs npm make \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY . /app
# torch's CPU wheels keep the image small (no CUDA libraries).
RUN pip install --index-url https://download.pytorch.org/whl/cpu torch \
    && pip install -e . \
    && if [ -f server/dashboard/package.json ]; then cd server/dashboard && npm ci --no-audit --no-fund; fi
EXPOSE 8765 22223
CMD ["qtm-live", "demo", "--ws-host", "0.0.0.0"]
