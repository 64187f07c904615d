#!/usr/bin/env bash
# Installs what the test suite needs on a fresh Debian machine of this kind (idempotent).
set -euo pipefail
need_apt=()
for tool in curl ffmpeg nginx wrk; do
  command -v "$tool" >/dev/null 2>&1 || need_apt+=("$tool")
done
# The live page is tested in headless Chromium through chromedriver (tests/http_page.rs).
command -v chromium >/dev/null 2>&1 || need_apt+=(chromium)
command -v chromedriver >/dev/null 2>&1 || need_apt+=(chromium-driver)
# RTSP is played by GStreamer's rtspsrc (plugins-good) with its JPEG decoder (plugins-good's
# jpegdec needs plugins-base's app/video libraries) in tests/rtsp_players.rs.
command -v gst-launch-1.0 >/dev/null 2>&1 || need_apt+=(gstreamer1.0-tools)
for plugin in gstreamer1.0-plugins-base gstreamer1.0-plugins-good; do
  dpkg -s "$plugin" >/dev/null 2>&1 || need_apt+=("$plugin")
done
# Recording's fault tests (tests/record.rs) mount a tmpfs and a loop-mounted ext4 they freeze:
# mount, losetup and fsfreeze (util-linux), mkfs.ext4 (e2fsprogs).
for tool in mount fsfreeze; do
  command -v "$tool" >/dev/null 2>&1 || need_apt+=(util-linux)
done
command -v mkfs.ext4 >/dev/null 2>&1 || need_apt+=(e2fsprogs)
# The sequencer co-simulation runs Elphel's x393 RTL in Icarus Verilog (tests/rtl_*.rs).
command -v iverilog >/dev/null 2>&1 || need_apt+=(iverilog)
if [ ${#need_apt[@]} -gt 0 ]; then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq "${need_apt[@]}"
fi
# promtool (Debian's prometheus package) checks /metrics; the server it ships is not started.
command -v promtool >/dev/null 2>&1 || { export DEBIAN_FRONTEND=noninteractive; apt-get update -qq; apt-get install -y -qq --no-install-recommends prometheus; }
# The Prometheus project's own Python parser reads every family /metrics serves.
python3 -c 'import prometheus_client' 2>/dev/null || python3 -m pip install --quiet --disable-pip-version-check 'prometheus-client==0.27.0'
# Camera-target checks (scripts/ci-target.sh): systemd-analyze and oelint-adv. The armv7
# toolchain is installed by cross/install-armv7-toolchain.sh when the target checks run.
command -v systemd-analyze >/dev/null 2>&1 || { export DEBIAN_FRONTEND=noninteractive; apt-get update -qq; apt-get install -y -qq --no-install-recommends systemd; }
python3 -m oelint_adv --version 2>/dev/null | grep -q '9.11.2' || python3 -m pip install --quiet --disable-pip-version-check 'oelint-adv==9.11.2'
# DSI point clouds are parsed with a real PLY reader in tests/tileproc_live.rs.
python3 -c 'import plyfile' 2>/dev/null || python3 -m pip install --quiet --disable-pip-version-check 'plyfile==1.1.2'
# ROS 2 messages are checked against rosbags' CDR and type hashes (tests/ros2_cdr.rs).
python3 -c 'import rosbags' 2>/dev/null || python3 -m pip install --quiet --disable-pip-version-check 'rosbags==0.11.9'
# camd's Zenoh topics and control queryable are exercised by Zenoh's own Python client
# (tests/zenoh_ros2.rs); its version is the zenoh crate's.
python3 -c 'import importlib.metadata as m, sys; sys.exit(m.version("eclipse-zenoh") != "1.10.2")' 2>/dev/null || python3 -m pip install --quiet --disable-pip-version-check 'eclipse-zenoh==1.10.2'
rustup component list --installed 2>/dev/null | grep -q '^rustfmt' || rustup component add rustfmt
rustup component list --installed 2>/dev/null | grep -q '^clippy' || rustup component add clippy
