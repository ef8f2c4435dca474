"""The scenario and fault lab: scripted scenario files (`scenario`), running them
(`scenario_run`) on local processes or on hosts in network namespaces this lab creates
(`netns`, `labrun`), the faults it injects (`faults`, `fuzz`) and the verdicts it checks
(`verdict`). It may import the schema, the runtime (its cores and Zenoh shells), the
dashboards and the deployment; never the command line (docs/architecture.md)."""
