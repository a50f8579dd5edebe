"""Orbax checkpoints of the whole train state, written atomically, restored with fallback.

Orbax writes each checkpoint into a temporary folder and renames it when complete, so a
process killed mid-write leaves the previous checkpoint intact. On restore, a checkpoint
that fails to load (corrupt, partial) is reported and the one before it is used.
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import jax
import orbax.checkpoint as ocp

from mjx_toolgym.sac.trainer import TrainState

LATER_FIELDS = ("eval_actor_params", "nstep_window")
"""`TrainState` fields added after checkpoints were first written, each None while its option
is off. Orbax records a None as a key that a restore must match, so a checkpoint leaves such
a field out while it is None: the checkpoints of runs without the option are then the ones
written before the field existed, and both load."""


class NoCheckpointError(ValueError):
    """A checkpoint directory holds no checkpoint (a run that has not finished an epoch)."""


def _strip_empty(tree):
    """Drops zero-size leaves (orbax cannot save them; mjx.Data has several)."""
    return jax.tree_util.tree_map(lambda x: None if x.size == 0 else x, tree)


def _saved_tree(state: TrainState) -> dict:
    """The state as a checkpoint holds it: its fields by name, `LATER_FIELDS` left out if None."""
    tree = {field.name: getattr(state, field.name) for field in dataclasses.fields(state)}
    for name in LATER_FIELDS:
        if tree[name] is None:
            del tree[name]
    return tree


def _refill(stripped, template):
    """Puts the zero-size leaves of `template` back into a restored `_strip_empty` tree."""
    leaves, treedef = jax.tree_util.tree_flatten(template)
    restored = iter(jax.tree_util.tree_leaves(stripped))
    return jax.tree_util.tree_unflatten(
        treedef, [leaf if leaf.size == 0 else next(restored) for leaf in leaves]
    )


class CheckpointManager:
    """Saves and restores `TrainState`s under `directory/<epoch>/`.

    Args:
      directory: the run's checkpoint folder.
      max_to_keep: how many of the newest checkpoints to keep.
    """

    def __init__(self, directory: Path, max_to_keep: int = 3):
        self.directory = Path(directory).absolute()
        self._options = ocp.CheckpointManagerOptions(
            max_to_keep=max_to_keep, create=True, enable_async_checkpointing=False
        )
        self._manager = self._open()
        # Where the last `restore_latest` moved damaged checkpoints to (None: it moved none).
        self.set_aside_note: str | None = None

    @classmethod
    def open_existing(cls, directory: Path) -> CheckpointManager | None:
        """The manager of `directory` if that folder exists, else None, creating nothing.

        For the checks that only read a run (is there a checkpoint?): opening a manager
        creates its folder, which would leave an empty one in a run that had none.
        """
        return cls(directory) if Path(directory).is_dir() else None

    def _open(self) -> ocp.CheckpointManager:
        return ocp.CheckpointManager(
            self.directory, item_names=("state", "replay"), options=self._options
        )

    def latest_epoch(self) -> int | None:
        """The newest saved epoch, or None."""
        return self._manager.latest_step()

    def save(self, epoch: int, state: TrainState, with_buffer: bool) -> None:
        """Saves `state` as epoch `epoch`; the replay buffer only if `with_buffer`."""
        core = _strip_empty(state.replace(replay=None))
        items = {"state": ocp.args.StandardSave(_saved_tree(core))}
        if with_buffer:
            items["replay"] = ocp.args.StandardSave(state.replay)
        self._manager.save(epoch, args=ocp.args.Composite(**items), force=True)
        self._manager.wait_until_finished()

    def _set_aside(self, epochs: list[int]) -> str:
        """Moves damaged checkpoints out of the way of the epochs that will be saved again.

        The run resumes from an older epoch and will reach these again, and orbax refuses to
        save over an existing step; the files are kept beside the folder, not deleted.
        """
        aside = self.directory.parent / f"{self.directory.name}_damaged"
        aside.mkdir(exist_ok=True)
        moved = []
        for epoch in epochs:
            target = aside / str(epoch)
            while target.exists():
                target = target.with_name(target.name + "_")
            (self.directory / str(epoch)).rename(target)
            moved.append(str(target))
        self._manager.close()  # it still lists the moved steps: start a fresh one
        self._manager = self._open()
        self.set_aside_note = f"the damaged checkpoint(s) moved to {', '.join(moved)}"
        return self.set_aside_note

    def restore_latest(
        self, template: TrainState, with_buffer: bool
    ) -> tuple[TrainState, int, str]:
        """Restores the newest loadable checkpoint into the structure of `template`.

        Returns:
          (state, epoch, a one-line note for the user).

        Raises:
          NoCheckpointError: the directory holds no checkpoint.
          ValueError: it holds some, and none of them loaded.
        (Their messages say what happened; what to do next is the caller's to add.)
        """
        self.set_aside_note = None
        epochs = sorted(self._manager.all_steps(), reverse=True)
        if not epochs:
            raise NoCheckpointError(f"no checkpoint in {self.directory}")
        core = template.replace(replay=None)
        abstract = jax.tree_util.tree_map(
            ocp.utils.to_shape_dtype_struct, _saved_tree(_strip_empty(core))
        )
        damaged = []
        for epoch in epochs:
            try:
                restored = self._manager.restore(
                    epoch, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract))
                )
            except Exception as err:  # orbax raises many types for damaged files
                warnings.warn(
                    f"checkpoint {self.directory / str(epoch)} failed to load ({err!s:.200}); "
                    "trying the previous one",
                    stacklevel=2,
                )
                damaged.append(epoch)
                continue
            stripped = _strip_empty(core).replace(**restored["state"])
            state = _refill(stripped, core).replace(replay=template.replay)
            note = f"resumed from epoch {epoch} ({self.directory / str(epoch)})"
            if damaged:
                note += f"; {self._set_aside(damaged)}"
            has_buffer = (self.directory / str(epoch) / "replay").exists()
            if with_buffer and has_buffer:
                buffer_abstract = jax.tree_util.tree_map(
                    ocp.utils.to_shape_dtype_struct, template.replay
                )
                buffer = self._manager.restore(
                    epoch, args=ocp.args.Composite(replay=ocp.args.StandardRestore(buffer_abstract))
                )["replay"]
                state = state.replace(replay=buffer)
                note += " with its replay buffer"
            elif has_buffer:
                note += (
                    "; its replay buffer was checkpointed but not asked for "
                    "(--checkpoint-buffer), so the buffer starts empty"
                )
            else:
                note += "; the replay buffer was not checkpointed and starts empty"
            return state, epoch, note
        raise ValueError(f"every checkpoint in {self.directory} failed to load")
