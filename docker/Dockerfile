# The heatmpc image: the service, the gateway and the emulated house share it.
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY service ./service
COPY migrations ./migrations
# The emulator extra brings EnergyPlus (about 200 MB) for the simulated house.
RUN pip install --no-cache-dir '.[emulator]'
ENV HEATMPC_DB_URL=sqlite:////data/heatmpc.db
VOLUME /data
EXPOSE 8000
ENTRYPOINT ["heatmpc"]
CMD ["serve", "--host", "0.0.0.0", "--port", "8000"]
