"""The center: the map server. One Zenoh session; registrations are decoded, validated and
queued by the subscriber callback, and ONE writer thread owns the map (RegisterScan), publishes
changed tiles, acknowledges, answers map queries from a snapshot and saves the map.

Entry point: `center.server.run_center(conf_json5, config, stop)`.
"""
