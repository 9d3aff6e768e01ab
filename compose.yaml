# fusemap on a GPU robot PC: `docker compose up` (the service), or `docker compose --profile demo up demo`
# (the service with the simulated robot mapping the corridor). Open http://ROBOT:8000/?token=$FUSEMAP_TOKEN.
# Needs the NVIDIA Container Toolkit; on a PC without a GPU remove the `deploy` blocks and set FUSEMAP_DEVICE=CPU:0.
x-fusemap: &fusemap
  build: .
  image: fusemap:latest
  environment:
    FUSEMAP_DEVICE: "${FUSEMAP_DEVICE:-CUDA:0}"
    FUSEMAP_TOKEN: "${FUSEMAP_TOKEN:?set FUSEMAP_TOKEN in .env or the environment}"
  ports:
    - "8000:8000"   # REST API, events, ingest, operator page
    - "8080:8080"   # live 3D view
  volumes:
    - fusemap-data:/data
  deploy:
    resources:
      reservations:
        devices:
          - driver: nvidia
            count: 1
            capabilities: [gpu]
  restart: unless-stopped

services:
  fusemap:
    <<: *fusemap
    # the encoder board's USB serial link and the USB cameras (RealSense, Azure Kinect)
    devices:
      - /dev/ttyUSB0:/dev/ttyUSB0
      - /dev/bus/usb:/dev/bus/usb
    group_add:
      - dialout
    command: ["serve", "--host", "0.0.0.0", "--port", "8000", "--viewer-port", "8080", "--data-dir", "/data"]

  demo:
    <<: *fusemap
    profiles: ["demo"]
    restart: "no"
    command: ["demo", "--no-browser", "--host", "0.0.0.0", "--port", "8000", "--viewer-port", "8080", "--data-dir", "/data"]

volumes:
  fusemap-data:
