"""The control loop's host process and what both sides of it share.

- `commands`: the loop's commands (declared once in `control_core.runtime.commands`) as the server's
  proxy methods and the loop process's dispatch;
- `shared_state`: the shared-memory layouts (the loop process's halt channel and heartbeat, the
  halt port listener's board), the one definition every writer and reader uses;
- `supervisor`: starting a process, watching its exit and heartbeat, killing it, backing off
  between restarts (the loop process and the halt port's listener);
- `child`: the loop process's side (the loop on its supervised driver and its helper threads);
- `process`: `LoopProcess`, the server's side (a `LoopHandle` proxying the loop process).

Importing the package imports nothing: `shared_state` and `supervisor` use the standard
library only (the halt port's listener imports them).
"""
