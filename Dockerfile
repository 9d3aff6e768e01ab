# fusemap appliance image for a GPU robot PC (NVIDIA Container Toolkit); the CPU path works without a GPU.
FROM nvidia/cuda:12.6.3-runtime-ubuntu22.04

ENV DEBIAN_FRONTEND=noninteractive \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1

# Python 3.11 and the system libraries Open3D needs (libusb, libGL, libgomp).
RUN apt-get update \
 && apt-get install -y --no-install-recommends software-properties-common \
 && add-apt-repository -y ppa:deadsnakes/ppa \
 && apt-get update \
 && apt-get install -y --no-install-recommends \
      python3.11 python3.11-venv libusb-1.0-0 libgl1 libgomp1 libglib2.0-0 \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/fusemap
RUN python3.11 -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH

# Dependencies first (cached layer), then the project itself.
COPY pyproject.toml README.md ./
COPY slam ./slam
COPY drivers ./drivers
COPY app ./app
COPY web ./web
RUN pip install --no-cache-dir . \
 && python -c "import open3d, slam, drivers, app"

RUN useradd --create-home --uid 1000 fusemap && mkdir -p /data && chown fusemap /data
USER 1000
VOLUME ["/data"]
ENV FUSEMAP_DEVICE=CUDA:0

# Until the service lands the image runs the mapping CLI: simulate a robot and map it.
ENTRYPOINT ["fusemap"]
CMD ["--help"]
