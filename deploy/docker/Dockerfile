# An isfm image: a debootstrap base (deploy/docker/build-images makes it
# and sets FROM: isfm-base, or isfm-opencv for the tracker; no registry is
# needed) and the binary, run as an unprivileged user.
FROM isfm-base:bookworm
COPY isfm /usr/local/bin/isfm
RUN useradd --system --uid 10001 --home-dir /work --create-home isfm \
    && mkdir /state /rig && chown isfm /state /rig
USER isfm
WORKDIR /work
ENV RUST_LOG=info,zenoh=warn NO_COLOR=1
ENTRYPOINT ["/usr/local/bin/isfm"]
