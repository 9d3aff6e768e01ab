# fusemap appliance image for a robot PC: FUSEMAP_DEVICE=auto maps on CUDA:0 where the NVIDIA Container
# Toolkit passes a GPU in (compose.gpu.yaml) and on CPU:0 otherwise.
# Two stages: the build stage makes the virtualenv; the runtime stage carries it and no build tools.
FROM nvidia/cuda:12.6.3-runtime-ubuntu22.04 AS build

ENV DEBIAN_FRONTEND=noninteractive PIP_NO_CACHE_DIR=1 PYTHONDONTWRITEBYTECODE=1
RUN apt-get update \
 && apt-get install -y --no-install-recommends software-properties-common \
 && add-apt-repository -y ppa:deadsnakes/ppa \
 && apt-get update \
 && apt-get install -y --no-install-recommends python3.11 python3.11-venv python3.11-dev build-essential \
 && rm -rf /var/lib/apt/lists/*
RUN python3.11 -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH
WORKDIR /src
# Dependencies first, exactly as locked with their hashes (a cached layer while only the code
# changes; `bash scripts/lock.sh` refreshes requirements.lock), then the project itself without any.
COPY requirements.lock ./
RUN pip install --no-cache-dir --require-hashes -r requirements.lock
COPY pyproject.toml README.md ./
COPY slam ./slam
COPY drivers ./drivers
COPY app ./app
COPY web ./web
RUN pip install --no-cache-dir --no-deps .

FROM nvidia/cuda:12.6.3-runtime-ubuntu22.04 AS runtime

ENV DEBIAN_FRONTEND=noninteractive PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1
# Python 3.11 and the libraries Open3D needs at run time (libusb, libGL, libgomp); no compilers.
RUN apt-get update \
 && apt-get install -y --no-install-recommends software-properties-common \
 && add-apt-repository -y ppa:deadsnakes/ppa \
 && apt-get update \
 && apt-get install -y --no-install-recommends python3.11 libusb-1.0-0 libgl1 libgomp1 libglib2.0-0 \
 && apt-get purge -y software-properties-common && apt-get autoremove -y \
 && rm -rf /var/lib/apt/lists/*
COPY --from=build /opt/venv /opt/venv
# TMPDIR: scratch on the data volume, not in the container's layer (a long session's submaps beyond
# loop_closure.memory_budget_mb go there, hundreds of MB each, removed when its run ends)
ENV PATH=/opt/venv/bin:$PATH FUSEMAP_DEVICE=auto FUSEMAP_DATA_DIR=/data TMPDIR=/data/tmp
RUN python -c "import open3d, slam, drivers, app, web" \
 && useradd --create-home --uid 1000 fusemap && mkdir -p /data/tmp && chown -R fusemap /data
USER 1000
VOLUME ["/data"]
# 8000: REST API, events, ingest, the operator page and the live 3D view (/viewer/, behind the token);
# the view's own server listens on 127.0.0.1:8080 inside the container only.
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
  CMD ["python", "-c", "import urllib.request,sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4).status != 200)"]
# The token comes from the environment (FUSEMAP_TOKEN); without one the service makes one in /data/token.
ENTRYPOINT ["fusemap"]
CMD ["serve", "--host", "0.0.0.0", "--port", "8000", "--viewer-port", "8080", "--data-dir", "/data"]
