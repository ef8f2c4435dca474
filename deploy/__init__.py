"""zendyn.deploy: deployment (an inventory of hosts, `zendyn spawn` over SSH, secured Zenoh
configs, systemd units) and, in `lab`, the scenario and fault lab. It may import the schema,
the runtime and the dashboards, never the command line (docs/architecture.md)."""
