# Prefect deployments of rinkflow for work pools (`prefect deploy`), documented in docs/SCALING.md.
#
#   prefect server start                                   # a persistent server (schedules need one)
#   export PREFECT_API_URL=http://127.0.0.1:4200/api
#   prefect work-pool create rinkflow-process --type process
#   prefect deploy --all                                   # registers the deployments below
#   prefect worker start --pool rinkflow-process           # on each machine that runs games
#
# Workers must see the same paths (videos, warehouse) — a shared filesystem — and have rinkflow
# installed (`make install`). Parameters can be overridden per run:
#   prefect deployment run ingest-season/nightly -p source=/data/videos/2026-27 -p season=2026-27
name: rinkflow
prefect-version: 3.9.4

pull:
  - prefect.deployments.steps.set_working_directory:
      directory: "{{ $RINKFLOW_HOME }}"

deployments:
  - name: nightly
    description: Ingest new games of the season folder every night (already processed games are skipped).
    entrypoint: flows/season.py:ingest_season
    work_pool:
      name: rinkflow-process
      job_variables:
        env:
          PREFECT_SERVER_ANALYTICS_ENABLED: "false"
          DO_NOT_TRACK: "1"
    schedules:
      - cron: "0 3 * * *"
        timezone: UTC
    parameters:
      source: "{{ $RINKFLOW_SOURCE }}"
      warehouse_dir: "{{ $RINKFLOW_WAREHOUSE }}"
      workers: 2

  - name: on-demand-dask
    description: Ingest a season with chunk tasks on a Dask cluster (set dask_address per run).
    entrypoint: flows/season.py:ingest_season
    work_pool:
      name: rinkflow-process
    parameters:
      source: "{{ $RINKFLOW_SOURCE }}"
      warehouse_dir: "{{ $RINKFLOW_WAREHOUSE }}"
      dask_address: "{{ $RINKFLOW_DASK_ADDRESS }}"
      workers: 4
