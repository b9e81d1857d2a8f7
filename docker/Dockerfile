# quadcloud server image: a thin wrapper over the same setup script the README uses.
#   docker build -f docker/Dockerfile -t quadcloud .
#   docker run -p 8080:8080 -v quadcloud-data:/data quadcloud
FROM debian:12
WORKDIR /src
COPY . /src
RUN QUADCLOUD_NO_BROWSER=1 scripts/setup.sh build && rm -rf /var/lib/apt/lists/*
EXPOSE 8080
VOLUME /data
ENTRYPOINT ["/src/build/server/quadcloud-server", "--listen", "0.0.0.0:8080", "--data-dir", "/data"]
