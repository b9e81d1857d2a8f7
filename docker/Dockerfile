# quadcloud image, one for every role. Two stages:
#   builder: the sources and the same scripts/setup.sh the README uses (toolchain, headers, build);
#   runtime: debian:12 with only the runtime libraries of docker/runtime-packages.txt, the installed
#            binaries and the web page (share/quadcloud/web), as a non-root user.
#   docker build -f docker/Dockerfile -t quadcloud .
#   docker run -p 8080:8080 -v quadcloud-data:/data quadcloud
FROM debian:12 AS builder
WORKDIR /src
COPY . /src
RUN QUADCLOUD_NO_BROWSER=1 QUADCLOUD_CMAKE_ARGS="-DQUADCLOUD_BUILD_TESTS=OFF -DQUADCLOUD_BUILD_BENCH=OFF" scripts/setup.sh build \
 && cmake --install build --prefix /opt/quadcloud

FROM debian:12 AS runtime
COPY docker/runtime-packages.txt /tmp/runtime-packages.txt
RUN apt-get update \
 && grep -v '^#' /tmp/runtime-packages.txt | xargs apt-get install -y --no-install-recommends \
 && rm -rf /var/lib/apt/lists/* /tmp/runtime-packages.txt \
 && useradd --system --uid 10001 --user-group --home-dir /data --no-create-home quadcloud \
 && mkdir -p /data && chown quadcloud:quadcloud /data
COPY --from=builder /opt/quadcloud /opt/quadcloud
ENV PATH=/opt/quadcloud/bin:$PATH
USER quadcloud
EXPOSE 8080
VOLUME /data
HEALTHCHECK --interval=15s --timeout=3s --start-period=10s --retries=3 \
  CMD curl -fsS http://127.0.0.1:8080/livez || exit 1
ENTRYPOINT ["/opt/quadcloud/bin/quadcloud-server", "--listen", "0.0.0.0:8080", "--data-dir", "/data"]
