# SENS studio, one replica: the CPU build of torch, the shipped weights, the frontend's
# node_modules. Nothing is downloaded at run time.
FROM node:20-bookworm-slim AS frontend
WORKDIR /app/frontend
COPY frontend/package.json frontend/package-lock.json ./
RUN npm ci --no-audit --no-fund

FROM python:3.11-slim-bookworm
WORKDIR /app
RUN pip install --no-cache-dir torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
COPY pyproject.toml README.md ./
COPY model model
COPY backend backend
COPY weights weights
COPY configs configs
# meshoptimizer (decimation) is built from source: a compiler for that step only. Installed in
# place (-e), as ./dev setup installs it: the server finds weights/ and frontend/ beside its code
RUN apt-get update && apt-get install -y --no-install-recommends g++ \
 && pip install --no-cache-dir -e ".[postgres]" \
 && apt-get purge -y g++ && apt-get autoremove -y && rm -rf /var/lib/apt/lists/*
COPY frontend frontend
COPY --from=frontend /app/frontend/node_modules frontend/node_modules
ENV SENS_HOST=0.0.0.0 SENS_PORT=8000 SENS_LOG_FORMAT=json
EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=3s CMD python -c "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/health')"
STOPSIGNAL SIGTERM
CMD ["sens", "serve"]
