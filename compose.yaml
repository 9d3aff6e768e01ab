# fusemap on a GPU robot PC: `docker compose up`.
# Needs the NVIDIA Container Toolkit; remove the `deploy` block to run on CPU (FUSEMAP_DEVICE=CPU:0).
services:
  fusemap:
    build: .
    image: fusemap:latest
    environment:
      FUSEMAP_DEVICE: "CUDA:0"
    volumes:
      - fusemap-data:/data
    # The simulated robot in the lab world, mapped on the GPU; results land in the fusemap-data volume.
    entrypoint: ["/bin/sh", "-c"]
    command:
      - fusemap simulate lab --out /data/lab --seed 1 && fusemap map /data/lab --out /data/map --device "$${FUSEMAP_DEVICE}"
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]
    restart: "no"

volumes:
  fusemap-data:
