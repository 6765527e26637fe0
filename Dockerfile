# PPAM Lab service image: the dashboard on the simulated rig by default.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PPAM_DATA=/data \
    NUMBA_CACHE_DIR=/var/cache/ppam-numba

WORKDIR /opt/ppam
COPY pyproject.toml README.md ./
COPY ppam_core ./ppam_core
COPY hardware ./hardware
COPY server ./server
RUN pip install ".[cluster]" \
    # compile the numba kernels (offline, the rig loop's, the procedures') once at build time
    && python -m server.cli.warm_kernels

VOLUME ["/data"]
EXPOSE 8000 8001
# Binding beyond loopback needs an explicit PPAM_TOKEN (the service refuses to start without it).
CMD ["ppam", "serve", "--backend", "sim", "--host", "0.0.0.0", "--port", "8000", "--data", "/data"]
