#!/usr/bin/env bash
# Make the certificates that secure qnav's Zenoh link: one certificate
# authority (CA) and one key and certificate per identity, signed by it.
# The certificate's common name (CN) is the identity the routers' access
# control knows: a client publishes only on keys of its own name
# (qnav/<robot>/<CN>/...), so the Coordinator's certificate (CN=coordinator)
# is the one that publishes the robot's motion and camera decisions, and only
# the operator role (CN operator or teleop, or $QNAV_OPERATORS) may teleoperate,
# set parameters and swap services.
#
#   deploy/make-certs.sh DIR [--san DNS:robot.local] [--san IP:192.168.1.20] [--days N] [--force] [NAME...]
#
# DIR/ca.pem            the CA certificate: every machine needs it
# DIR/ca-key.pem        the CA's private key: keep it off the robot (it signs new identities)
# DIR/NAME/cert.pem     NAME's certificate (CN=NAME, usable as TLS server and client)
# DIR/NAME/key.pem      NAME's private key (mode 600)
#
# Without NAMEs it makes the default set: both routers, the simulator or robot
# driver (base), every service, the supervisor (qnav up's swaps), teleop and
# operator (qnav ls/tap/param/swap).  An
# existing CA is reused, so running it again with a new NAME adds one identity
# to the same CA; an existing identity is kept unless --force.  Router
# certificates carry the subject alternative names the other side connects to
# (a Zenoh TLS client checks them): localhost and 127.0.0.1 always, plus every
# --san (the robot's and the off-board computer's host names or addresses).
# Needs the openssl command line (OpenSSL 1.1.1 or later).
set -euo pipefail

usage() { sed -n '2,/^[^#]/{/^#/p}' "$0" | sed 's/^# \{0,1\}//'; exit "${1:-2}"; }

DIR=""
DAYS=825
FORCE=0
SANS=()
NAMES=()
while [ $# -gt 0 ]; do
  case "$1" in
    -h|--help) usage 0 ;;
    --san) [ $# -ge 2 ] || { echo "make-certs: --san needs a value such as DNS:robot.local or IP:10.0.0.2" >&2; exit 2; }
           case "$2" in DNS:?*|IP:?*) SANS+=("$2") ;; *) echo "make-certs: --san $2: must be DNS:NAME or IP:ADDRESS" >&2; exit 2 ;; esac
           shift 2 ;;
    --days) [ $# -ge 2 ] && [[ "$2" =~ ^[1-9][0-9]*$ ]] || { echo "make-certs: --days needs a positive whole number" >&2; exit 2; }
            DAYS=$2; shift 2 ;;
    --force) FORCE=1; shift ;;
    -*) echo "make-certs: unknown option $1" >&2; usage ;;
    *) if [ -z "$DIR" ]; then DIR=$1; else NAMES+=("$1"); fi; shift ;;
  esac
done
[ -n "$DIR" ] || { echo "make-certs: the output directory is missing" >&2; usage; }
command -v openssl >/dev/null || { echo "make-certs: the openssl command is needed (apt-get install openssl)" >&2; exit 1; }
if [ ${#NAMES[@]} -eq 0 ]; then
  NAMES=(robot-router offboard-router base coordinator communicator pilot vision visual_memory map_manager
         target_tracker risk_manager rescuer supervisor teleop operator)
fi
for n in "${NAMES[@]}"; do
  [[ "$n" =~ ^[A-Za-z0-9_-]+$ ]] || { echo "make-certs: identity $n: must be letters, digits, '_' or '-'" >&2; exit 2; }
done

umask 077
mkdir -p "$DIR"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

if [ -f "$DIR/ca.pem" ] && [ ! -f "$DIR/ca-key.pem" ]; then
  # a machine's copy (deploy/README.md step 2): its CA cannot sign here, and is never replaced
  for n in "${NAMES[@]}"; do
    if [ ! -f "$DIR/$n/cert.pem" ] || [ ! -f "$DIR/$n/key.pem" ] || [ $FORCE -eq 1 ]; then
      echo "make-certs: $DIR holds the CA certificate but not its key, so $n cannot be made here: make it where" \
           "ca-key.pem is and copy it in" >&2
      exit 1
    fi
  done
  echo "kept the certificates in $DIR (their CA's key is elsewhere)"
  exit 0
fi
if [ ! -f "$DIR/ca.pem" ]; then
  openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$DIR/ca-key.pem" 2>/dev/null
  cat >"$work/ca.cnf" <<EOF
[req]
distinguished_name = dn
prompt = no
x509_extensions = v3_ca
[dn]
CN = qnav CA
O = qnav
[v3_ca]
basicConstraints = critical, CA:TRUE
keyUsage = critical, keyCertSign, cRLSign
subjectKeyIdentifier = hash
EOF
  openssl req -x509 -new -key "$DIR/ca-key.pem" -sha256 -days "$DAYS" -config "$work/ca.cnf" -out "$DIR/ca.pem"
  chmod 644 "$DIR/ca.pem"
  echo "made the CA: $DIR/ca.pem (its key $DIR/ca-key.pem signs identities: keep it off the robot)"
fi

made=0
for n in "${NAMES[@]}"; do
  d="$DIR/$n"
  if [ -f "$d/cert.pem" ] && [ -f "$d/key.pem" ] && [ $FORCE -eq 0 ]; then
    echo "kept $d (--force makes it again)"
    continue
  fi
  mkdir -p "$d"
  openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$d/key.pem" 2>/dev/null
  openssl req -new -key "$d/key.pem" -subj "/CN=$n/O=qnav" -out "$work/$n.csr"
  {
    echo "basicConstraints = critical, CA:FALSE"
    echo "keyUsage = critical, digitalSignature, keyEncipherment"
    echo "extendedKeyUsage = serverAuth, clientAuth"
    echo "subjectKeyIdentifier = hash"
    echo "authorityKeyIdentifier = keyid"
    case "$n" in
      *router*) san="DNS:localhost,IP:127.0.0.1"
                for s in ${SANS[@]+"${SANS[@]}"}; do san="$san,$s"; done
                echo "subjectAltName = $san" ;;
    esac
  } >"$work/$n.ext"
  openssl x509 -req -in "$work/$n.csr" -CA "$DIR/ca.pem" -CAkey "$DIR/ca-key.pem" -CAcreateserial \
    -CAserial "$DIR/ca.srl" -sha256 -days "$DAYS" -extfile "$work/$n.ext" -out "$d/cert.pem" 2>/dev/null
  chmod 600 "$d/key.pem"
  chmod 644 "$d/cert.pem"
  chmod 755 "$d"
  made=$((made + 1))
done
chmod 755 "$DIR"
echo "made $made identities in $DIR (CA valid $DAYS days)"
