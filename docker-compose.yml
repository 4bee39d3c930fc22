# isfm as a vehicle and a base station, each on its own network, joined
# only by the Zenoh router (which sits on both, as a radio link's gateway
# would). Images: deploy/docker/build-images (no registry needed).
#
# One command runs it end to end and checks what the base recorded:
#
#   deploy/docker/demo                      # the simulated scenario
#   deploy/docker/demo --dataset DIR        # a EuRoC folder through the tracker
#
# or by hand (docker-compose v1 or `docker compose`):
#
#   docker-compose --profile sim up --exit-code-from sim
#   docker-compose down -v
#
# Settings, from the environment (or a .env file beside this one):
#   ISFM_OUT       host folder for the recording           [./isfm-compose]
#   ISFM_UID/GID   who owns what is written there          [10001]
#   ISFM_SCENARIO  sim scenario (generic, circle, ...)     [generic]
#   ISFM_DURATION  simulated seconds                       [30]
#   ISFM_SEED      sim seed                                [0]
#   ISFM_CALIB_PRIOR  where the mounting estimate starts   [perturbed:5,0.1]
#   ISFM_DATASET   EuRoC folder for the dataset profile
#   ISFM_IMU_WINDOW  extra imu-ingest flags (--start-ns/--end-ns), which
#                  deploy/docker/demo sets to the images' span

version: "3.9"

x-isfm: &isfm
  image: isfm:latest
  init: true
  environment:
    RUST_LOG: ${RUST_LOG:-info,zenoh=warn}
  # Clients of the router only: no scouting, nothing listens.
  restart: "no"

networks:
  # Neither network reaches outside the host.
  vehicle:
    internal: true
  base:
    internal: true

volumes:
  # The simulated rig's sensor files, written by `rig`.
  rig:
  # The estimator's checkpoint: a restarted estimator container resumes
  # from it (`docker-compose restart estimator`); `down -v` forgets it.
  estimator-state:
  # How far imu-ingest has published (`--resume`): a restarted ingest
  # goes on after it instead of sending the dataset from its start again.
  imu-ingest-state:
  # The validator's running sums (`--resume`): a restarted validator goes
  # on with the run's metrics instead of starting them over. An `up`
  # after a finished run without `down -v` finds these files: the ingest
  # then publishes nothing and says so (the validator sees the new run's
  # time start over and starts afresh).
  validator-state:

services:
  router:
    <<: *isfm
    command: router --listen tcp/0.0.0.0:7447
    networks: [vehicle, base]

  # ---- the vehicle ----
  # The simulated rig's calibration files (what a real vehicle carries in
  # its configuration): the camera's intrinsics for the estimator. Its
  # mounting is only where the sim puts the camera; the estimator starts
  # from ISFM_CALIB_PRIOR and estimates it.
  rig:
    <<: *isfm
    profiles: [sim]
    command: sim --scenario ${ISFM_SCENARIO:-generic} --duration 0.1 --quiet --out /rig/sim
    network_mode: none
    volumes: ["rig:/rig"]

  estimator:
    <<: *isfm
    profiles: [sim]
    command: >-
      estimator --dataset /rig/sim --calib-prior ${ISFM_CALIB_PRIOR:-perturbed:5,0.1}
      --resume /state/estimator.checkpoint --reorder-window-ms 1000
      --mode client --connect tcp/router:7447
    networks: [vehicle]
    volumes: ["estimator-state:/state", "rig:/rig:ro"]
    depends_on:
      router: {condition: service_started}
      rig: {condition: service_completed_successfully}

  # The same estimator for the dataset profile: the dataset's own
  # sensor.yaml files are its camera configuration.
  estimator-dataset:
    <<: *isfm
    profiles: [dataset]
    command: >-
      estimator --dataset /data --calib-prior ${ISFM_CALIB_PRIOR:-perturbed:5,0.1}
      --resume /state/estimator.checkpoint --reorder-window-ms 1000
      --mode client --connect tcp/router:7447
    networks: [vehicle]
    volumes: ["estimator-state:/state", "${ISFM_DATASET:-./no-dataset-given}:/data:ro"]
    depends_on: [router]

  sim:
    <<: *isfm
    profiles: [sim]
    command: >-
      sim --scenario ${ISFM_SCENARIO:-generic} --duration ${ISFM_DURATION:-30}
      --seed ${ISFM_SEED:-0} --publish --wait-for-subscriber 30 --quiet
      --mode client --connect tcp/router:7447
    networks: [vehicle]
    depends_on: [estimator, logger, validator]

  imu-ingest:
    <<: *isfm
    profiles: [dataset]
    command: >-
      imu-ingest /data --wait-for-subscriber 30 ${ISFM_IMU_WINDOW:-}
      --resume /state/imu-ingest.resume
      --mode client --connect tcp/router:7447
    networks: [vehicle]
    volumes: ["imu-ingest-state:/state", "${ISFM_DATASET:-./no-dataset-given}:/data:ro"]
    depends_on: [estimator-dataset, logger, validator, tracker]

  tracker:
    <<: *isfm
    # The one service that links OpenCV.
    image: isfm-tracker:latest
    profiles: [dataset]
    command: >-
      tracker --dataset /data --cam 0 --wait-for-subscriber 30
      --mode client --connect tcp/router:7447
    networks: [vehicle]
    volumes: ["${ISFM_DATASET:-./no-dataset-given}:/data:ro"]
    depends_on: [estimator-dataset, logger, validator]

  # ---- the base station ----
  logger:
    <<: *isfm
    user: "${ISFM_UID:-10001}:${ISFM_GID:-10001}"
    command: logger --output /out/recording.mcap --mode client --connect tcp/router:7447
    networks: [base]
    volumes: ["${ISFM_OUT:-./isfm-compose}:/out"]
    depends_on: [router]

  validator:
    <<: *isfm
    command: >-
      validator --resume /state/validator.resume
      --mode client --connect tcp/router:7447
    networks: [base]
    volumes: ["validator-state:/state"]
    depends_on: [router]
