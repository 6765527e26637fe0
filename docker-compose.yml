# PPAM Lab: `docker compose up` runs the dashboard on the simulated rig at http://localhost:8000
# (set PPAM_TOKEN in the environment or an .env file: it is the operator login).
# `docker compose --profile cluster up` adds a Dask scheduler and two workers for the studies:
#   docker compose exec ppam ppam study sweep --dask tcp://dask-scheduler:8786 --out /data/sweep
services:
  ppam:
    build: .
    image: ppam-lab:latest
    command: ["ppam", "serve", "--backend", "sim", "--host", "0.0.0.0", "--port", "8000", "--data", "/data"]
    environment:
      PPAM_TOKEN: ${PPAM_TOKEN:?set PPAM_TOKEN to the operator token}
      PPAM_DATA: /data
      PPAM_ALLOWED_HOSTS: ${PPAM_ALLOWED_HOSTS:-}  # DNS names the dashboard is reached under (others: 421)
    ports:
      - "127.0.0.1:8000:8000"
      - "127.0.0.1:8001:8001"  # the rig process's e-stop listener (the dashboard's button posts to it)
    volumes:
      - ppam-data:/data
    restart: unless-stopped

  dask-scheduler:
    image: ppam-lab:latest
    profiles: ["cluster"]
    command: ["dask", "scheduler", "--port", "8786", "--dashboard-address", ":8787"]
    ports:
      - "127.0.0.1:8787:8787"

  dask-worker-1:
    image: ppam-lab:latest
    profiles: ["cluster"]
    command: ["dask", "worker", "tcp://dask-scheduler:8786", "--nworkers", "1", "--nthreads", "1"]
    depends_on: [dask-scheduler]

  dask-worker-2:
    image: ppam-lab:latest
    profiles: ["cluster"]
    command: ["dask", "worker", "tcp://dask-scheduler:8786", "--nworkers", "1", "--nthreads", "1"]
    depends_on: [dask-scheduler]

volumes:
  ppam-data:
