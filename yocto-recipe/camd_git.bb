# nooelint: oelint.var.bbclassextend - a daemon for the camera's FPGA: target only.
SUMMARY = "Real-time camera daemon for Zynq-7000 multi-sensor cameras"
DESCRIPTION = "camd drives the x393 FPGA and MT9P006 sensors of Elphel NC393-class \
               cameras: frame-synchronous sequencers, compressor, tile processor, HTTP and \
               control servers. It runs as a systemd notify service with a frame-thread \
               watchdog."
# nooelint: oelint.vars.homepageping - the project's placeholder address; CI has no internet.
HOMEPAGE = "https://example.invalid/camd"
BUGTRACKER = "https://example.invalid/camd/issues"
SECTION = "multimedia"
CVE_PRODUCT = "camd"
# camd is GPL-3.0-or-later (Cargo.toml); the crates it links carry their own licenses
# (MIT / Apache-2.0 / Unicode-3.0 / Zlib), see camd-crates.inc.
LICENSE = "GPL-3.0-or-later"
# The repository has no license text of its own yet (only Cargo.toml's license field): point
# at OE's copy of the GPL-3.0-or-later text until a COPYING file is added to the repo.
# nooelint: oelint.var.licenseremotefile - no license file in the source tree yet.
LIC_FILES_CHKSUM = "file://${COMMON_LICENSE_DIR}/GPL-3.0-or-later;md5=1c76c4cc354acaac30ed4d5eefea7245"

PV = "0.1.0+git"

SRC_URI = "git://example.invalid/camd.git;protocol=https;branch=main"
# The release commit to build; camd-crates.inc must be regenerated from that commit's
# Cargo.lock (yocto-recipe/gen-crates-inc.py) whenever SRCREV moves.
SRCREV = "3a66d951bc1089c1f36cdb7d35b1208921dd51f3"

# Scarthgap (5.0 LTS) layout; from Styhead on: S = "${UNPACKDIR}/git" (docs/target.md).
S = "${WORKDIR}/git"

inherit cargo cargo-update-recipe-crates systemd useradd

require ${BPN}-crates.inc

# The workspace root holds Cargo.lock; the package lives in daemon/.
CARGO_SRC_DIR = "daemon"
CARGO_LOCK_SRC_DIR = "${S}"

# The Cortex-A9 NEON tune (DEFAULTTUNE = "cortexa9thf-neon") reaches rustc through
# rust-target-config as -C target-cpu=cortex-a9 and +neon; nothing recipe-specific is needed.

do_compile() {
    oe_cargo_build --bin camd
}

# Not cargo_do_install: it would also install the library's rlib.
do_install() {
    install -d ${D}${bindir}
    install -m 0755 ${B}/target/${CARGO_TARGET_SUBDIR}/camd ${D}${bindir}/camd

    install -d ${D}${systemd_system_unitdir}
    install -m 0644 ${S}/systemd/camd.service ${D}${systemd_system_unitdir}/camd.service
    install -m 0644 ${S}/systemd/camd.socket ${D}${systemd_system_unitdir}/camd.socket

    install -d ${D}${sysconfdir}/camd
    install -m 0644 ${S}/systemd/camd.toml ${D}${sysconfdir}/camd/camd.toml

    install -d ${D}${nonarch_base_libdir}/udev/rules.d
    install -m 0644 ${S}/systemd/99-camd-uio.rules ${D}${nonarch_base_libdir}/udev/rules.d/99-camd-uio.rules
}

# camd.socket is installed but not enabled: socket activation is optional.
SYSTEMD_SERVICE:${PN} = "camd.service"
SYSTEMD_AUTO_ENABLE:${PN} = "enable"

USERADD_PACKAGES = "${PN}"
USERADD_PARAM:${PN} = "--system --no-create-home --home-dir /run/camd --shell /sbin/nologin --user-group camd"

CONFFILES:${PN} = "${sysconfdir}/camd/camd.toml"
FILES:${PN} += "${nonarch_base_libdir}/udev/rules.d/99-camd-uio.rules"

# UIO access on the camera: the generic UIO platform driver (device-tree nodes
# compatible = "generic-uio", kernel argument uio_pdrv_genirq.of_id=generic-uio).
RRECOMMENDS:${PN} += "kernel-module-uio-pdrv-genirq"

COMPATIBLE_HOST = "(arm|x86_64).*-linux"
