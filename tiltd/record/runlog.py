"""Opening a run's log the way the daemon should: config section, metadata and attachments.

``open_run_log`` turns the ``[record]`` section and what the daemon knows at start (effective
config, firmware profile files, robot description, the replay factory, run facts) into a
``Recorder`` whose every file explains itself:

metadata ``tiltd.config`` (effective config, JSON), ``tiltd.run`` (object, tilt_control,
scenario, mode, friction, alpha_deg...), ``tiltd.controller`` (``factory`` for replay,
``class`` the controller's qualified class name), ``tiltd.versions``
(tiltd, python, mcap, platform and the caller's extras, e.g. firmware versions);
attachments ``config.toml``, ``firmware_profiles/<name>.toml``, ``robot/<name>``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from tiltd.record.writer import Recorder, new_log_path


def run_metadata(config: Mapping[str, Any] | None = None, run: Mapping[str, Any] | None = None,
                 controller_factory: str | None = None,
                 versions: Mapping[str, str] | None = None,
                 controller_class: str | None = None) -> dict[str, Any]:
    """The metadata records of a run log (see the module docstring)."""
    meta: dict[str, Any] = {}
    if config is not None:
        meta["tiltd.config"] = dict(config)
    if run is not None:
        meta["tiltd.run"] = dict(run)
    controller: dict[str, str] = {}
    if controller_factory is not None:
        controller["factory"] = controller_factory
    if controller_class is not None:
        controller["class"] = controller_class
    if controller:
        meta["tiltd.controller"] = controller
    if versions is not None:
        meta["tiltd.versions"] = {str(k): str(v) for k, v in versions.items()}
    return meta


def run_attachments(config_toml: str | None = None,
                    firmware_profiles: Mapping[str, str | bytes] | None = None,
                    robot_description: tuple[str, str | bytes] | None = None,
                    ) -> dict[str, str | bytes]:
    """The attachments of a run log: config text, profile files by name, robot file."""
    att: dict[str, str | bytes] = {}
    if config_toml is not None:
        att["config.toml"] = config_toml
    for name, text in (firmware_profiles or {}).items():
        att[f"firmware_profiles/{Path(name).stem}.toml"] = text
    if robot_description is not None:
        name, text = robot_description
        att[f"robot/{Path(name).name}"] = text
    return att


def open_run_log(section: Any, *, base_dir: str | Path | None = None,
                 config: Mapping[str, Any] | None = None, config_toml: str | None = None,
                 firmware_profiles: Mapping[str, str | bytes] | None = None,
                 robot_description: tuple[str, str | bytes] | None = None,
                 controller_factory: str | None = None, run: Mapping[str, Any] | None = None,
                 versions: Mapping[str, str] | None = None, controller_class: str | None = None,
                 **option_overrides: Any) -> Recorder | None:
    """A recorder for one run from a ``RecordSection``; None when recording is disabled.

    Args:
        section: the ``[record]`` section (``enabled``, ``dir`` and the option fields);
            ``dir`` is always a directory (``logs.v2`` too), each run a new file in it.
        base_dir: where a relative ``dir`` is resolved (default: the working directory).
        option_overrides: ``RecordSection`` fields to override (e.g. ``validate=True``).

    Raises:
        RecordError: the log file cannot be created.
    """
    if not getattr(section, "enabled", True):
        return None
    directory = Path(getattr(section, "dir", "logs"))
    if base_dir is not None and not directory.is_absolute():
        directory = Path(base_dir) / directory
    options = dataclasses.replace(section, **option_overrides)
    return Recorder(new_log_path(directory), options,
                    metadata=run_metadata(config, run, controller_factory, versions,
                                          controller_class),
                    attachments=run_attachments(config_toml, firmware_profiles,
                                                robot_description))
