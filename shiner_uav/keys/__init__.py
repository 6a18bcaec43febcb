"""The swarm's keys: identities (Ed25519), the roster, TLS certificates, MAVLink signing keys.

`keyring` is the only module that reads or writes key files; `roster`, `certs` and
`zenoh_profiles` build data and text; `mavlink_signing` sends SETUP_SIGNING.
"""
