# docker compose -f docker/compose.yaml up -d   (from the repository root)
# The udev rules in docker/99-amr-console.rules give the devices these stable names.
services:
  amr-console:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: amr-console:latest
    restart: unless-stopped
    devices:
      - /dev/hokuyo:/dev/hokuyo      # Hokuyo URG-04LX (USB ACM or RS-232 adapter)
      - /dev/compass:/dev/compass    # electronic compass / AHRS (RS-232)
      - /dev/plc:/dev/plc            # PLC1 (RS-232; PLC2..4 behind it on RS-485)
      # Video4Linux capture (docs/video.md, "Capture devices"). `switched` wiring: the one
      # grabber behind PLC1's video switch; [devices.video] urls = ["/dev/camera"].
      - /dev/camera:/dev/camera
      # `per_camera` wiring: one device per camera instead of the line above, and
      # urls = ["/dev/camera1", "/dev/camera2", "/dev/camera3"] in the settings.
      # - /dev/camera1:/dev/camera1
      # - /dev/camera2:/dev/camera2
      # - /dev/camera3:/dev/camera3
      # Without any camera, remove these lines: a listed device that is missing on the host
      # stops the container from starting (the server itself only shows a video fault).
    cap_add:
      - SYS_NICE                     # the control thread under SCHED_FIFO ([server] control_rt_priority)
    ulimits:
      rtprio: 10
    group_add:
      - dialout
      - video                        # /dev/video* belong to group video
    ports:
      - "8000:8000"
    volumes:
      - amr-data:/data               # users, maps, revisions, recordings (MCAP)
      - ./amr-console.toml:/config/amr-console.toml:ro
    stop_grace_period: 10s           # the server stops the tracks and saves the map

volumes:
  amr-data:
