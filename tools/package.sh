#!/usr/bin/env bash
# Builds covisd's Debian package with cargo-deb (daemon/Cargo.toml, [package.metadata.deb];
# installs cargo-deb first where it is missing) and checks it: the files, the conffile, the
# maintainer scripts, the architecture, and that the unit's ExecStart= and Documentation=
# name files the package installs. Exits non-zero, naming what is wrong, otherwise. Then
# shows that the check fails on a copy of the package without its unit. Arguments go to
# `cargo deb` (tools/cross-arm64.sh passes `--target aarch64-unknown-linux-gnu --no-build`).
# Prints the path of the .deb on its last line.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

if ! cargo deb --version >/dev/null 2>&1; then
  cargo install cargo-deb --locked
fi

# The architecture dpkg calls the target (host: dpkg's own).
arch="$(dpkg --print-architecture)"
args=("$@")
for ((i = 0; i < ${#args[@]}; i++)); do
  target=""
  case "${args[i]}" in
    --target) target="${args[i + 1]:-(none)}" ;;
    --target=*) target="${args[i]#--target=}" ;;
  esac
  case "$target" in
    "") ;;
    aarch64-*) arch=arm64 ;;
    x86_64-*) arch=amd64 ;;
    *) echo "package.sh: no dpkg architecture known for target $target" >&2; exit 2 ;;
  esac
done

deb="$(nice cargo deb -p covisd --locked "$@" | tail -n 1)"
[[ -f $deb ]] || { echo "package.sh: cargo deb made no .deb (it printed: $deb)" >&2; exit 1; }

# Checks the package at $1 for architecture $2; prints each problem and returns non-zero.
check() {
  local deb=$1 want_arch=$2 bad=0 contents unit
  contents="$(dpkg-deb --contents "$deb" | awk '{print $NF}' | sed 's#^\./#/#')"
  for f in /usr/bin/covisd /usr/lib/systemd/system/covisd.service /etc/covisd/covisd.toml \
      /usr/share/doc/covisd/examples/covisd-gpu.conf /usr/share/doc/covisd/README.md \
      /usr/lib/systemd/system/covis-ibss@.service /usr/lib/covisd/covis-ibss \
      /usr/share/doc/covisd/examples/ibss-wlan0.conf \
      /usr/share/doc/covisd/examples/90-covis-unmanaged.conf \
      /usr/share/doc/covisd/deployment.md /usr/share/doc/covisd/local-api.md \
      /usr/share/doc/covisd/protocol.md /usr/share/doc/covisd/LICENSE-APACHE \
      /usr/share/doc/covisd/LICENSE-MIT /usr/share/doc/covisd/copyright; do
    grep -qxF "$f" <<<"$contents" || { echo "$deb: $f is missing"; bad=1; }
  done
  grep -qxF /etc/covisd/covisd.toml <<<"$(dpkg-deb --info "$deb" conffiles 2>/dev/null)" ||
    { echo "$deb: /etc/covisd/covisd.toml is not a conffile"; bad=1; }
  grep -q 'groupadd --system covis' <<<"$(dpkg-deb --info "$deb" postinst 2>/dev/null)" ||
    { echo "$deb: its postinst does not create the group covis"; bad=1; }
  for script in prerm postrm; do
    dpkg-deb --info "$deb" "$script" >/dev/null 2>&1 || { echo "$deb: no $script"; bad=1; }
  done
  # cargo-deb's $auto needs dpkg-shlibdeps (dpkg-dev); without it the package would
  # silently depend on nothing of the C library.
  grep -q 'libc6' <<<"$(dpkg-deb --field "$deb" Depends)" ||
    { echo "$deb: Depends names no libc6 (is dpkg-dev installed?)"; bad=1; }
  local got_arch
  got_arch="$(dpkg-deb --field "$deb" Architecture)"
  [[ $got_arch == "$want_arch" ]] || { echo "$deb: architecture $got_arch, not $want_arch"; bad=1; }
  # The unit must point at what the package installs.
  unit="$(dpkg-deb --fsys-tarfile "$deb" | tar -xO ./usr/lib/systemd/system/covisd.service 2>/dev/null || true)"
  local exec doc
  exec="$(sed -n 's/^ExecStart=\([^ ]*\).*/\1/p' <<<"$unit")"
  doc="$(sed -n 's#^Documentation=file://##p' <<<"$unit")"
  for f in "$exec" "$doc"; do
    [[ -n $f ]] && grep -qxF "$f" <<<"$contents" ||
      { echo "$deb: the unit names ${f:-nothing} (ExecStart=/Documentation=), not in the package"; bad=1; }
  done
  return "$bad"
}

check "$deb" "$arch" >&2 || { echo "package.sh: $deb fails its check" >&2; exit 1; }
dpkg-deb --info "$deb" | sed -n 's/^ \(Package\|Version\|Architecture\|Depends\|Installed-Size\):/\1:/p' >&2

# The check must be able to fail: a copy without the unit.
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
dpkg-deb --raw-extract "$deb" "$work/tree"
rm "$work/tree/usr/lib/systemd/system/covisd.service"
dpkg-deb --root-owner-group --build "$work/tree" "$work/broken.deb" >/dev/null
if check "$work/broken.deb" "$arch" >"$work/broken.log"; then
  echo "package.sh: the check passed a package without its unit" >&2
  exit 1
fi
grep -q 'covisd.service is missing' "$work/broken.log" ||
  { echo "package.sh: the check missed the missing unit: $(cat "$work/broken.log")" >&2; exit 1; }
echo "package.sh: $deb ok ($arch; a copy without its unit fails the check)" >&2
echo "$deb"
