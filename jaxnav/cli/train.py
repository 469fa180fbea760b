"""train.py's logic: parse flags, check the output folder, run, print a one-line summary."""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

from jaxnav import compiler, config, config_toml
from jaxnav.config import STUDY_STEPS, ConfigError, TrainConfig
from jaxnav.env.robot import Robot
from jaxnav.maps import rosmap
from jaxnav.maps.errors import MapError
from jaxnav.maps.files import ROS_SUFFIXES
from jaxnav.train import checkpoint
from jaxnav.train.lock import RunLock, remove_partial_writes


def parser() -> argparse.ArgumentParser:
    p = config.Parser(prog="train.py", description="Train a jaxnav DDPG agent on a map.")
    config.add_arguments(p)
    p.add_argument("--paper", action="store_true",
                   help="the paper's configuration: train.png with straight-line guidance and no action penalty "
                        "(--procedural 0 --guidance euclidean --action-reg 0); flags given beside it still apply")
    p.add_argument("--resume", metavar="DIR", default=None,
                   help="continue the run in DIR from its last checkpoint (its stored config is used; "
                        "--total-steps may extend it)")
    p.add_argument("--overwrite", action="store_true", help="replace a run already in the output folder")
    p.add_argument("--config", metavar="FILE", default=None,
                   help="settings from a TOML file, keyed by the flags' names (num-envs = 512); flags given here "
                        "override it")
    p.add_argument("--tensorboard", metavar="DIR", default=None,
                   help="also log every metrics.csv column to TensorBoard in DIR (the tensorboard extra)")
    p.add_argument("--dump-config", action="store_true",
                   help="print the run's settings as such a file and exit (with --resume: the stored run's)")
    hosts = p.add_argument_group("hosts (jax.distributed; one process per host, the same command on each)")
    hosts.add_argument("--coordinator", metavar="HOST:PORT", default=None, help="address of process 0")
    hosts.add_argument("--num-processes", type=config._int, default=1, help="processes in all (default: %(default)s)")
    hosts.add_argument("--process-id", type=config._int, default=0, help="this process's index (default: %(default)s)")
    hosts.add_argument("--distributed", action="store_true",
                       help="let jax.distributed find the cluster itself (SLURM, Open MPI)")
    hosts.add_argument("--host-timeout", type=config._int, default=120, metavar="SECONDS",
                       help="how long to wait for every process to join, and after a lost peer's last heartbeat "
                            "(default: %(default)s)")
    return p


def coordinator_address(text: str) -> str:
    """HOST:PORT, checked (ConfigError naming --coordinator)."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ConfigError(f"--coordinator {text}: expected HOST:PORT with a port in [1, 65535]")
    return text


def join(jax, ns: argparse.Namespace) -> None:
    """`jax.distributed.initialize` within --host-timeout: saying whom it waits for, and ending the process
    with one line if they do not all come (JAX's own timeout aborts with a C++ stack, later)."""
    import inspect
    import threading
    n, me, timeout = ns.num_processes, ns.process_id, ns.host_timeout
    who = f"the other {n - 1} process(es)" if me == 0 else f"process 0 at {ns.coordinator}"
    print(f"joining {n} processes: waiting up to {timeout} s for {who} (--host-timeout)", file=sys.stderr, flush=True)

    def give_up():
        late = f"the other {n - 1} process(es)" if me == 0 else "process 0"
        print(f"error: --coordinator {ns.coordinator}: {late} did not join within {timeout} s (--host-timeout); "
              f"start the same command on every host with --process-id 0 to {n - 1}", file=sys.stderr, flush=True)
        os._exit(2)

    known = inspect.signature(jax.distributed.initialize).parameters
    extra = {k: v for k, v in {"initialization_timeout": timeout + 60,
                                "heartbeat_timeout_seconds": timeout}.items() if k in known}
    timer = threading.Timer(timeout, give_up)
    timer.daemon = True
    timer.start()
    try:
        jax.distributed.initialize(ns.coordinator, n, me, **extra)
    finally:
        timer.cancel()


def parse(argv: list[str]) -> argparse.Namespace:
    """The flags; under --config the file's settings as defaults, then under --paper the paper's: the flags
    given override both (ConfigError naming the file's key that cannot work)."""
    p = parser()
    ns = p.parse_args(argv)
    defaults = config_toml.read_toml(ns.config) if ns.config else {}
    if "map" in defaults:  # a repeatable flag: given on the command line, it replaces the file's
        file_maps = defaults.pop("map")
        if not given(argv, "map"):
            defaults["map"] = [m for m in file_maps.split(",") if m]
    defaults.update(config.PAPER if ns.paper else {})
    if defaults:
        p.set_defaults(**defaults)
        ns = p.parse_args(argv)
    return ns


def start_hosts(ns: argparse.Namespace) -> None:
    """Join the other processes of a multi-host run, before JAX is used (CPU collectives over gloo)."""
    if ns.coordinator is None and not ns.distributed and ns.num_processes == 1:
        return
    if ns.num_processes < 1:
        raise ConfigError(f"--num-processes must be >= 1, got {ns.num_processes}")
    if not 1 <= ns.host_timeout <= 86_400:
        raise ConfigError(f"--host-timeout must be in [1, 86400] seconds, got {ns.host_timeout}")
    if ns.coordinator is not None:
        coordinator_address(ns.coordinator)
    if ns.coordinator is not None and not 0 <= ns.process_id < ns.num_processes:
        raise ConfigError(f"--process-id {ns.process_id} must be in [0, --num-processes {ns.num_processes})")
    import jax
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    if ns.coordinator is None and ns.num_processes > 1 and not ns.distributed:
        raise ConfigError("--num-processes needs --coordinator HOST:PORT (or --distributed)")
    try:
        if ns.distributed and ns.coordinator is None:
            jax.distributed.initialize()
        else:
            join(jax, ns)
    except (RuntimeError, ValueError) as e:
        raise ConfigError(f"--coordinator {ns.coordinator}: cannot join the other processes ({e})") from None


def default_out(cfg: TrainConfig) -> str:
    names = cfg.map_names
    stem = os.path.splitext(os.path.basename(names[0]))[0] if len(names) == 1 and not cfg.generated_maps else "bank"
    return os.path.join("runs", f"{stem}-{time.strftime('%Y%m%d-%H%M%S')}")


def prepare_out(path: str, overwrite: bool) -> None:
    """Create the output folder; refuse one holding another run unless told to overwrite."""
    if os.path.exists(path) and not os.path.isdir(path):
        raise ConfigError(f"--out {path}: exists and is not a folder")
    if os.path.exists(os.path.join(path, checkpoint.FILENAME)) and not overwrite:
        raise ConfigError(f"--out {path}: holds another run; pass --resume {path} to continue it or --overwrite")
    try:
        os.makedirs(path, exist_ok=True)
        probe = os.path.join(path, ".write-test")
        with open(probe, "w"):
            pass
        os.unlink(probe)
    except OSError as e:
        raise ConfigError(f"--out {path}: cannot write there ({e.strerror})") from None


def given(argv: list[str], field: str) -> bool:
    """Whether the command line names the flag of a config field (or one of its old names)."""
    names = [config.flag_of(field), *config.old_flags(field)]
    return any(a == name or a.startswith(name + "=") for a in argv for name in names)


RESUMABLE = ("total_steps", "devices")  # what a resumed run may change


def resume_clashes(stored: TrainConfig, asked: TrainConfig, argv: list[str], paper: bool) -> list[str]:
    """The flags given beside --resume that would change the stored run, as 'FLAG VALUE (the run: VALUE)'."""
    out = []
    for f in dataclasses.fields(TrainConfig):
        named = given(argv, f.name) or (paper and f.name in config.PAPER)
        if f.name in RESUMABLE or not named:
            continue
        new, old = getattr(asked, f.name), getattr(stored, f.name)
        if f.name == "procedural":
            new = asked.procedural_maps
        if new != old and not (f.name == "out" and not new):
            out.append(f"--{f.name.replace('_', '-')} {new} (the run: {old})")
    return out


def warnings_for(cfg: TrainConfig) -> list[str]:
    """Settings that work but likely not as meant."""
    total = cfg.steps_run
    if cfg.warmup_steps >= total:
        return [f"--warmup-steps {cfg.warmup_steps:,} covers the whole run of {total:,} env steps: every action "
                "is random and the greedy policy is never trained on its own; lower --warmup-steps"]
    harder = cfg.robot != Robot() or cfg.disc_count or cfg.agents > 1
    if harder and cfg.total_steps == TrainConfig.total_steps:  # the default length is the static point agent's
        return [f"the default --total-steps {cfg.total_steps:,} is the static point agent's: a robot, discs or a "
                f"fleet learn for longer (a diff-drive robot among 8 discs: 83.2% greedy success on its bank at "
                f"{cfg.total_steps:,} steps against 97.2% at {STUDY_STEPS:,}, docs/speed.md); pass --total-steps "
                f"{STUDY_STEPS} or more"]
    return []


def resolve(ns: argparse.Namespace, argv: list[str]) -> tuple[TrainConfig, str, checkpoint.Loaded | None]:
    """The config, output folder and (when resuming) the loaded checkpoint named by the flags."""
    if ns.resume:
        loaded = checkpoint.load(ns.resume)
        cfg = loaded.config
        clashes = resume_clashes(cfg, config.from_args(ns), argv, ns.paper)
        if clashes:
            raise ConfigError(f"--resume {ns.resume} continues the run as it was set up; {', '.join(clashes)} "
                              "differ from it: drop them, or start a new run in another --out")
        for flag in RESUMABLE:  # a resumed run may go on longer, or on other devices
            if given(argv, flag):
                cfg = dataclasses.replace(cfg, **{flag: getattr(ns, flag)})
        cfg = dataclasses.replace(cfg, out=ns.resume)
        import jax
        if cfg.devices > len(jax.devices()) and not given(argv, "devices"):  # written on more devices than here
            print(f"resuming on the {len(jax.devices())} device(s) here (the run had --devices {cfg.devices})",
                  file=sys.stderr)
            cfg = dataclasses.replace(cfg, devices=0)
        return config.validate(cfg), ns.resume, loaded
    cfg = config.from_args(ns)
    if cfg.robot_radius_m or cfg.robot_max_speed_m:  # metres on ROS maps: the maps' resolution gives cells
        from jaxnav.train import bank
        cfg = bank.in_cells(cfg)
    cfg = config.validate(cfg)
    out = cfg.out or default_out(cfg)
    return dataclasses.replace(cfg, out=out), out, None


def collective_failed(e: Exception) -> bool:
    """Whether an error is a cross-process collective's failure (a peer gone) rather than this process's."""
    text = str(e).lower()
    return type(e).__name__ in ("JaxRuntimeError", "XlaRuntimeError") or "gloo" in text or "heartbeat" in text


def lost_peer(e: Exception, out: str) -> None:
    """End this process of a multi-host run whose collective failed (another process died or left) with
    one line and exit code 3, at once: JAX's own shutdown would wait on the lost process and abort with a
    C++ stack. Every checkpoint is written whole or not at all, so the last one stands."""
    first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    import jax
    print(f"error: process {jax.process_index()} lost another process of this run ({first[:160]}); the last "
          f"checkpoint is kept in {out}: start every process again with --resume {out}", file=sys.stderr, flush=True)
    sys.stdout.flush()
    os._exit(3)


def remove_unused(out: str) -> None:
    """Remove a run folder this run made and wrote nothing to but its lock."""
    from jaxnav.train.lock import FILENAME
    if os.path.isdir(out) and os.listdir(out) == [FILENAME]:
        os.unlink(os.path.join(out, FILENAME))
        os.rmdir(out)


def check_memory(cfg: TrainConfig, map_shape: tuple[int, int], n_maps: int = 1) -> None:
    """Refuse up front a run that cannot fit in the memory available now."""
    from jaxnav.train.memory import available_bytes, estimate_bytes
    need, have = estimate_bytes(cfg, map_shape, n_maps), available_bytes()
    if need["total"] > have:
        gib = lambda b: f"{b / 2**30:.1f} GiB"
        raise ConfigError(
            f"this run needs about {gib(need['total'])} (replay buffer {gib(need['buffer'])} for --buffer-size "
            f"{cfg.buffer_size:,} x --num-seeds {cfg.num_seeds}, {gib(need['envs'])} for --num-envs "
            f"{cfg.num_envs:,}, map {gib(need['maps'])}) but only {gib(have)} is available")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    try:
        ns = parse(argv)
        if ns.dump_config:
            cfg = checkpoint.load(ns.resume).config if ns.resume else config.validate(config.from_args(ns))
            print(config_toml.to_toml(cfg), end="")
            return 0
        compiler.use_cache()  # a later run of the same config loads its programs
        start_hosts(ns)
        cfg, out, loaded = resolve(ns, argv)
        import jax
        writer = jax.process_index() == 0
        for line in warnings_for(cfg) if writer else []:
            print(f"warning: {line}", file=sys.stderr)
        from jaxnav.train import bank, loop
        if ns.tensorboard and writer:  # the extra, before any write
            from jaxnav.train.records import need_tensorboard
            need_tensorboard(ns.tensorboard)
        maps = bank.bank_for(cfg, loaded.bank if loaded is not None else None)  # map errors before any write
        for m in maps if loaded is None and writer else []:
            if m.name.lower().endswith(ROS_SUFFIXES):
                print(f"map {m.name}: {rosmap.frame_line(m.name, cfg.resolution)}", file=sys.stderr)
        shape = tuple(max(m.blocked.shape[k] for m in maps) for k in (0, 1))
        check_memory(cfg, shape, len(maps))
        from jaxnav.train import parallel
        parallel.layout_for(cfg)  # device errors before any write too
        lock = None
        made = writer and loaded is None and not os.path.exists(out)  # removed again if the run never starts
        if writer:
            if loaded is None:
                prepare_out(out, ns.overwrite)
            lock = RunLock(out, "--resume" if loaded is not None else "--out")  # one run writes a folder
            for path in remove_partial_writes(out):
                print(f"removed {path}, a write a killed run left unfinished", file=sys.stderr)
        try:
            summary = loop.train(cfg, out, loaded, maps=maps, board_dir=ns.tensorboard)
        except (RuntimeError, ValueError) as e:  # a collective that failed: JAX raises either, by version
            if jax.process_count() > 1 and collective_failed(e):
                lost_peer(e, out)
            if made and isinstance(e, (ConfigError, MapError)):
                remove_unused(out)
            raise
        finally:
            if lock is not None:
                lock.release()
    except (ConfigError, MapError, checkpoint.CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # a write that failed (a full disk): every file is written whole or not at all
        where = e.filename or out
        kept = os.path.exists(os.path.join(out, checkpoint.FILENAME))
        then = (f"the last checkpoint in {out} stands: free some space and resume with python train.py --resume {out}"
                if kept else "no checkpoint was written yet")
        print(f"error: cannot write {where} ({e.strerror or e}); {then}", file=sys.stderr)
        return 2
    except Exception as e:  # noqa: BLE001 - the NaN guard and other run failures: one line, not a traceback
        from jaxnav.train.loop import RunError
        if isinstance(e, RunError):
            print(f"error: {e}", file=sys.stderr)
            return 3
        raise
    if not writer:
        return 0
    g = summary["greedy_success"]
    succ = ", ".join(f"{x:.1%}" for x in g)
    rate = summary["env_steps"] * cfg.num_seeds / max(summary["wall_s"], 1e-9)
    if summary["status"] == "interrupted":
        print(f"interrupted at {summary['env_steps']:,} env steps; checkpoint saved. "
              f"Resume with: python train.py --resume {out}")
        return 130
    print(f"done: {summary['env_steps']:,} env steps x {cfg.num_seeds} seed(s) in {summary['wall_s']:.0f} s "
          f"({rate / 1e3:.1f}k steps/s, compile {summary['compile_s']:.0f} s); greedy success {succ} "
          f"on {summary['eval_episodes']} fresh start/goal pairs; saved to {out}")
    return 0
