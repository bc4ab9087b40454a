# qvis serve in a container.
#
#   docker build -t qvis .
#   docker run -p 8080:8080 -v qvis-data:/data -e QVIS__SERVER__TOKEN=... qvis
#
# The server listens on 0.0.0.0 here, so it refuses to start without a token
# (uploads, builds and deletes need `Authorization: Bearer TOKEN`).
# The sample scenes of `scenes/` are served from the image; archives and job
# records live on the /data volume, so a restarted container loads its
# archives instead of rebuilding them. Mount a scenes folder over
# /srv/qvis/scenes to serve your own. Probes: GET /healthz, GET /readyz.

# ---- build ------------------------------------------------------------------
FROM rust:1.95-slim-bookworm AS builder
WORKDIR /src
COPY . .
RUN cargo build --release --locked --bin qvis

# ---- run --------------------------------------------------------------------
FROM debian:bookworm-slim
RUN useradd --system --uid 10001 --home-dir /data --shell /usr/sbin/nologin qvis \
    && mkdir -p /data/archives \
    && chown -R qvis:qvis /data
COPY --from=builder /src/target/release/qvis /usr/local/bin/qvis
COPY scenes /srv/qvis/scenes
WORKDIR /srv/qvis
ENV QVIS__SERVER__BIND=0.0.0.0:8080 \
    QVIS__STORAGE__SCENES=/srv/qvis/scenes \
    QVIS__STORAGE__ARCHIVES=/data/archives
EXPOSE 8080
# A named volume starts as the image's /data (owned by qvis); a bind mount
# must be writable by uid 10001.
VOLUME /data
USER qvis
# Exec form: qvis is PID 1 and gets SIGTERM, finishing requests in flight and
# recording running builds as interrupted (re-queued at the next start).
CMD ["qvis", "serve"]
