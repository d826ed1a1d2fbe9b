"""The tool, one sub-package per step of the data flow (docs/layout.md): data, evaluation,
mapping, training, experiments, reports and cli, each importing only the ones below it."""
