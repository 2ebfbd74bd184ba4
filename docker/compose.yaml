# The service with the simulated station (no hardware needed), on 127.0.0.1:8080 of the
# host only. From the repository root:
#   docker compose -f docker/compose.yaml up --build
# The first start creates an operator key and prints it once: docker compose logs.
# Written without a Docker engine at hand: it has never been run (README, "Docker").
name: teslacharge
services:
  teslacharge:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: teslacharge:dev
    # No --config: the only station is the simulated sim-1 that --sim adds.
    command: ["serve", "--sim", "--listen", "0.0.0.0:8080", "--db", "/data/teslacharge.db"]
    ports:
      - "127.0.0.1:8080:8080"
    volumes:
      - teslacharge-data:/data
    # Lets each station's control thread run with SCHED_FIFO (README, "Docker").
    cap_add:
      - SYS_NICE
    # On SIGTERM the supervisor first brings the arm to a safe stop (a plug-out may be
    # under way); give it time before the engine kills the process.
    stop_grace_period: 30s
    restart: unless-stopped

volumes:
  teslacharge-data:
