"""One robot across machines: hosts manifests, agents, certificates, access control.

``manifest`` reads and checks a hosts manifest; ``placement`` turns a
scenario and a manifest into what runs where; ``certs`` makes and checks the
CA and the per-host and per-role certificates; ``access`` generates Zenoh
access control from the catalogue; ``protocol`` is the agent's control
protocol; ``agent`` is ``polybot agent``; ``remote`` is the launcher's side
of it. See docs/hosts.md.
"""
