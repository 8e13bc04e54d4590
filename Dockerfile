# robocal calibration workbench: the Streamlit wizard on port 8501.
#
#   docker build -t robocal .
#   docker run --rm -p 127.0.0.1:8501:8501 -v robocal-data:/data robocal
#
# Serial devices (drawstring sensor, dial indicator, robot controller) are passed through per device, e.g.
#   docker run --rm -p 127.0.0.1:8501:8501 -v robocal-data:/data \
#       --device /dev/ttyUSB0 --device /dev/ttyUSB1 --group-add dialout robocal
# and named in RIG.toml (step 3 · Capture → Serial devices) by their path inside the container (/dev/ttyUSB0).
# Sessions (samples, results, Rerun recordings) live in the volume at $ROBOCAL_DATA (/data).
# The embedded Rerun viewer (Archive step) listens on two more ports, fixed here (9090 web viewer, 9876 its data) and
# bound to 0.0.0.0 inside the container (ROBOCAL_VIEWER_BIND; 127.0.0.1 stays the default outside Docker, and
# 127.0.0.1 inside a container is unreachable from the host). Publish them on the host's loopback too:
#   docker run --rm -p 127.0.0.1:8501:8501 -p 127.0.0.1:9090:9090 -p 127.0.0.1:9876:9876 -v robocal-data:/data robocal
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    ROBOCAL_DATA=/data \
    ROBOCAL_VIEWER_BIND=0.0.0.0 \
    ROBOCAL_VIEWER_PORT=9090 \
    ROBOCAL_VIEWER_GRPC_PORT=9876 \
    OPENBLAS_NUM_THREADS=1 \
    OMP_NUM_THREADS=1 \
    MKL_NUM_THREADS=1

# Non-root user in the dialout group (serial ports); the data volume belongs to it.
RUN groupadd --system --gid 10001 robocal \
    && useradd --system --uid 10001 --gid robocal --groups dialout --create-home --home-dir /home/robocal robocal \
    && mkdir -p /data \
    && chown robocal:robocal /data

# Install the package (the same step tests/test_app_docker.py runs in a fresh venv).
WORKDIR /src
COPY pyproject.toml README.md ./
COPY robocal ./robocal
COPY robocal_plots ./robocal_plots
COPY drivers ./drivers
COPY sessions ./sessions
COPY app ./app
RUN python -m pip install . \
    && rm -rf /src

# The hardened Streamlit settings are read from the working directory.
WORKDIR /app
COPY .streamlit ./.streamlit

USER robocal
VOLUME ["/data"]
EXPOSE 8501 9090 9876
HEALTHCHECK --interval=30s --timeout=5s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8501/_stcore/health', timeout=4).status == 200 else 1)"]
CMD ["python", "-m", "app.launch", "--server.address", "0.0.0.0", "--server.port", "8501"]
