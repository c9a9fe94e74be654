# The qnav image, in layers that change at different rates (deploy/build-image.sh
# makes the context and the base, qnav-base:SUITE, from nothing with debootstrap):
#   1. the locked dependencies (uv.lock): rebuilt only when they change;
#   2. qnav itself, the scenarios and the deploy files: rebuilt with the code.
ARG BASE=qnav-base:bookworm
FROM ${BASE}
ENV PATH=/opt/qnav/venv/bin:/usr/local/bin:/usr/bin:/bin \
    OPENBLAS_NUM_THREADS=1 \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
# the build host's CA bundle (a proxy's CA, if any), for pip only; Debian's pip honours REQUESTS_CA_BUNDLE
COPY requirements.txt host-ca.crt /tmp/build/
RUN set -e; if [ -s /tmp/build/host-ca.crt ]; then export REQUESTS_CA_BUNDLE=/tmp/build/host-ca.crt; fi; \
    python3 -m venv /opt/qnav/venv; \
    /opt/qnav/venv/bin/pip install -q --no-cache-dir --require-hashes -r /tmp/build/requirements.txt; \
    rm -rf /tmp/build
COPY wheel/ /tmp/wheel/
RUN /opt/qnav/venv/bin/pip install -q --no-cache-dir --no-deps /tmp/wheel/*.whl && rm -rf /tmp/wheel \
    && qnav --help >/dev/null
COPY opt/ /opt/qnav/
WORKDIR /opt/qnav
ENTRYPOINT ["qnav"]
