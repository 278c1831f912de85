"""Batches in rounds: many independent estimations share a set of lanes.

A vmapped estimation runs until its slowest member has converged, and every lane
pays for every pass.  Here the estimation is a :class:`ped_jax._oem._solve.Progress`
that can stop after any pass: each round advances every lane by a few passes,
the members that have finished leave (their solution is formed and reported), and
queued members take their lanes.  When the queue is empty the lanes are gathered
into a smaller bucket as they empty, so the tail does not run half-empty lanes.
Each round is dispatched before the host builds the results of the members that
finished in the round before, so that host work overlaps the round's computation.

The lane axis is sharded over the devices of ``jax.devices()`` (GPUs or TPUs;
on CPU at most one device fewer than the cores, see :func:`default_devices`);
the pool of members' data is replicated.  Lane counts are the device count times a power of
two, so a bounded number of programs is compiled: one per lane bucket.
"""

from __future__ import annotations

import dataclasses
import os
import threading

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

from .._compile import program
from .._oem._solve import TRACES, Progress, advance, begin, finish, make_stage

PASSES_PER_ROUND = 2
SHRINK = 2  # gather the lanes into a bucket this many times smaller once it fits
MIN_LANES = 4
AHEAD_THREADS = 2  # threads compiling the smaller buckets ahead of need
MIN_GATHERED = 16  # ... but not below this: each bucket is a program to compile
MAX_GATHERED = 64  # and a batch's least bucket is a quarter of its first, clamped to these two
FINISH_LANES = (8, 64)  # the solutions of finished members are formed this many at a time
MEMORY_FRACTION = 0.5  # of the device's free memory, for the lanes of a batch
_WORK_FACTOR = 4  # a lane's temporaries (the Jacobian pass's tangents) over its state and a pass's output


class Pool(eqx.Module):
    """Every member's start, transform and data, stacked (padded to a bucket)."""

    z0: jax.Array
    tr: object
    data: list


class Static(eqx.Module):
    """What every lane shares: the problem's static part, the settings, the schedule."""

    problem: object = eqx.field(static=True)
    method: str = eqx.field(static=True)
    capacity: int = eqx.field(static=True)
    settings: object
    schedule: object
    fixed: jax.Array


def _lane(st: Static, pool: Pool, m, plain=None):
    """Member m's OEM stage and start, gathered from the pool."""
    take = lambda a: a[m]  # noqa: E731
    tr, data = jax.tree_util.tree_map(take, pool.tr), jax.tree_util.tree_map(take, pool.data)
    return make_stage(st.problem, st.method, st.settings, tr, st.fixed, data, plain), pool.z0[m]


def _coupled_round(schedule, member, fresh, lanes: Progress):
    """Whether every lane with a member is coupled for the whole round: in a coupled stage
    with only coupled ones after it (a fresh lane from stage 0).  One flag for all lanes,
    so that the lanes take the plain equations by a real branch, not a select of both."""
    coupled = jnp.all(schedule.KO > 0, axis=(1, 2))  # the padding stages are coupled
    from_here = jnp.flip(jnp.cumprod(jnp.flip(coupled))) > 0
    s = jnp.where(fresh, 0, lanes.s)
    return jnp.all(jnp.where(member >= 0, from_here[s], True))


# The programs are jax.jit, not eqx.filter_jit, which waits for its result: the host works
# on (the last round's results, the next round's lanes) while a program runs.
@program(jit=jax.jit)
def _begin(st: Static, pool: Pool, member) -> Progress:
    """Every lane's estimation before its first pass (a lane with no member is finished)."""
    TRACES["solve_batch"] += 1

    def one(m):
        stage, z0 = _lane(st, pool, jnp.maximum(m, 0))
        p = begin(stage, st.capacity, st.schedule, z0)
        return eqx.tree_at(lambda q: q.finished, p, m < 0)

    return jax.vmap(one)(member)


@program(jit=jax.jit)
def _advance(st: Static, pool: Pool, member, fresh, lanes: Progress, budget) -> Progress:
    """Start the fresh lanes' members, then up to ``budget`` passes on every unfinished lane."""
    TRACES["solve_batch"] += 1
    plain = _coupled_round(st.schedule, member, fresh, lanes)

    def one(m, new, p):
        stage, z0 = _lane(st, pool, jnp.maximum(m, 0), plain)
        p = jax.lax.cond(new, lambda: begin(stage, st.capacity, st.schedule, z0), lambda: p)
        p = eqx.tree_at(lambda q: q.finished, p, p.finished | (m < 0))
        return advance(stage, st.schedule, p, budget)

    return jax.vmap(one)(member, fresh, lanes)


@program(jit=jax.jit)
def _finish(st: Static, pool: Pool, member, sub: Progress):
    """The solutions of the members ``member``, whose finished estimations are ``sub``."""
    TRACES["solve_batch"] += 1

    def one(m, p):
        stage, _ = _lane(st, pool, m)
        return finish(stage, p)

    return jax.vmap(one)(member, sub)


@program(jit=jax.jit, static_argnames="mesh")
def _gather(lanes: Progress, slots, mesh=None) -> Progress:
    """The lanes ``slots``; with a mesh, ``slots`` are each device's own (local) lane indices, and
    each device gathers from its own lanes: no lane's estimation moves between devices (or hosts)."""
    def take(lanes, slots):
        return jax.tree_util.tree_map(lambda a: a[slots], lanes)

    if mesh is None:
        return take(lanes, slots)
    lanes_spec = PartitionSpec("lanes")
    return jax.shard_map(take, mesh=mesh, in_specs=(lanes_spec, lanes_spec), out_specs=lanes_spec)(lanes, slots)


# -- placement -------------------------------------------------------------------------
class Placement:
    """Where lanes live: sharded along a one-axis mesh of all devices, or one device."""

    def __init__(self, devices=None):
        self.devices = list(devices if devices is not None else default_devices())
        self.mesh = jax.sharding.Mesh(np.array(self.devices), ("lanes",)) if len(self.devices) > 1 else None

    @property
    def n(self) -> int:
        return len(self.devices)

    def _put(self, tree, spec):
        if self.mesh is None:  # device_put: jnp.asarray compiles a small program per shape
            return jax.device_put(tree)
        sharding = NamedSharding(self.mesh, spec)

        def put(a):
            a = np.asarray(a)
            return jax.make_array_from_callback(a.shape, sharding, lambda idx: a[idx])

        return jax.tree_util.tree_map(put, tree)

    def lanes(self, tree):
        return tree if self.mesh is None else jax.device_put(tree, NamedSharding(self.mesh, PartitionSpec("lanes")))

    def per_lane(self, a):
        return self._put(a, PartitionSpec("lanes"))

    def replicated(self, tree):
        return self._put(tree, PartitionSpec())

    def host(self, tree):
        """The arrays of ``tree`` (split along the lanes) as NumPy, whole.  Lanes on other
        processes come in one collective for the whole tree: its leaves packed into bytes."""
        leaves, treedef = jax.tree_util.tree_flatten(tree)
        if all(not isinstance(a, jax.Array) or a.is_fully_addressable for a in leaves):
            return jax.tree_util.tree_unflatten(treedef, [np.asarray(a) for a in leaves])
        from jax.experimental import multihost_utils

        packed = np.asarray(multihost_utils.process_allgather(_packed(leaves), tiled=True))
        out, at = [], 0
        for a in leaves:
            size = int(np.prod(a.shape[1:], dtype=int)) * a.dtype.itemsize
            piece = np.ascontiguousarray(packed[:, at:at + size])
            out.append(piece.view(a.dtype).reshape(a.shape))
            at += size
        return jax.tree_util.tree_unflatten(treedef, out)


@program(jit=jax.jit)
def _packed(leaves):
    """Every leaf's bytes, lane by lane: (lanes, total bytes) uint8."""
    def as_bytes(a):
        a = a.reshape(a.shape[0], -1)
        if a.dtype == jnp.bool_:
            return a.astype(jnp.uint8)
        return jax.lax.bitcast_convert_type(a, jnp.uint8).reshape(a.shape[0], -1)

    return jnp.concatenate([as_bytes(a) for a in leaves], axis=1)


def default_devices() -> list:
    """All devices; on CPU at most one fewer than the cores per process.  Forced host devices
    (``--xla_force_host_platform_device_count``) share one thread pool with jaxlib's
    batched LAPACK kernels, which wait on it: with a device per core a batched SVD
    waits for a thread that never frees (measured: 256 lanes on 2 devices, 2 cores).
    Each process has a pool of its own, so the cap counts each process's devices
    (the smallest cap of all processes, that every process builds the same mesh)."""
    devices = jax.devices()
    if devices[0].platform == "cpu":
        per = max(1, min(jax.local_device_count(), (os.cpu_count() or 1) - 1))
        per = _least_over_processes(per)
        local = {p: [d for d in devices if d.process_index == p] for p in range(jax.process_count())}
        devices = [d for d in devices if local[d.process_index].index(d) < per]
    return devices


def _least_over_processes(n: int) -> int:
    """The smallest of every process's ``n`` (a collective: every process calls it)."""
    if jax.process_count() == 1:
        return n
    from jax.experimental import multihost_utils

    return int(np.min(multihost_utils.process_allgather(np.int64(n))))


def _pow2(n: int) -> int:
    return 1 << max(int(n) - 1, 0).bit_length()


def lane_bucket(n: int, n_devices: int, down: bool = False) -> int:
    """Lanes for n members: the device count times a power of two (rounded up, or down so
    that no lane starts empty), at least MIN_LANES."""
    per = -(-max(n, 1) // n_devices)
    per = _pow2(per) if not down else 1 << (max(n // n_devices, 1).bit_length() - 1)
    return n_devices * max(per, _pow2(-(-MIN_LANES // n_devices)))


def _free_memory(device) -> int | None:
    try:
        stats = device.memory_stats() or {}
    except Exception:  # noqa: BLE001  (CPU devices may not report)
        stats = {}
    if "bytes_limit" in stats:
        return int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def lane_bytes(st: Static, pool: Pool) -> int:
    """Memory of one lane: its carried estimation, its data and what a pass forms (the errors
    and Jacobians), times the Jacobian pass's temporaries."""
    def one(p):
        stage, z0 = _lane(st, p, 0)
        return begin(stage, st.capacity, st.schedule, z0)

    shapes = jax.eval_shape(one, pool)
    size = sum(np.prod(a.shape) * a.dtype.itemsize for a in jax.tree_util.tree_leaves(shapes))
    size += sum(np.prod(a.shape[1:]) * a.dtype.itemsize for a in jax.tree_util.tree_leaves(pool))
    n_res = sum(int(np.prod(d.Z.shape[1:])) for d in pool.data)
    size += 8 * n_res * (2 * pool.z0.shape[1] + 1)  # a pass's errors and Jacobians (in θ and in z)
    return int(_WORK_FACTOR * size)


def memory_lanes(st: Static, pool: Pool, placement: Placement) -> int | None:
    """The most lanes the devices' free memory holds (None where it is not known); across
    processes the least any holds, that every process runs the same lanes."""
    mine = [d for d in placement.devices if d.process_index == jax.process_index()]
    free = _free_memory(mine[0] if mine else jax.local_devices()[0])
    per = -1 if free is None else max(1, int(MEMORY_FRACTION * free // lane_bytes(st, pool)))
    per = _least_over_processes(per) if jax.process_count() > 1 and placement.mesh is not None else per
    return None if per < 0 else per * placement.n


# -- the rounds ------------------------------------------------------------------------
@dataclasses.dataclass
class RoundStats:
    """What a batch spent: lane passes (every lane of every round's longest pass count)
    against the passes the members needed themselves."""

    members: int = 0
    rounds: int = 0
    lane_passes: int = 0
    member_passes: int = 0
    lane_buckets: tuple = ()

    @property
    def overhead(self) -> float:
        return self.lane_passes / max(self.member_passes, 1)


class _Ahead:
    """The smaller lane buckets' programs, compiled in two background threads while the first
    bucket compiles and its rounds run: XLA's compile releases the GIL, so the compiles overlap
    each other and the rounds (256 maneuvers, 2 cores: first call 35 s -> 31 s).  Each is
    compiled by running it on empty lanes (every lane finished: no pass runs), which fills the
    programs' own caches; a round that needs a bucket waits for its compile instead of
    starting a second one."""

    def __init__(self, st: Static, pool: Pool, sizes, placement: Placement, budget):
        self._ready = {B: threading.Event() for B in sizes}
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._compile, name="ped_jax lane buckets", daemon=True,
                                          args=(st, pool, sizes[i::AHEAD_THREADS], placement, budget))
                         for i in range(AHEAD_THREADS)]
        for t in self._threads:
            t.start()

    def _compile(self, st, pool, sizes, placement, budget):
        for B in sizes:
            if self._stop.is_set():
                self._ready[B].set()
                continue
            try:
                empty = placement.per_lane(np.full(B, -1))
                lanes = _begin(st, pool, empty)
                jax.block_until_ready(_advance(st, pool, empty, placement.per_lane(np.zeros(B, bool)), lanes,
                                               budget))
            except Exception:  # noqa: BLE001  (the round that needs the bucket compiles it, and says why)
                pass
            finally:
                self._ready[B].set()

    def wait(self, B: int) -> None:
        if B in self._ready:
            self._ready[B].wait()

    def close(self) -> None:
        """No further buckets; returns once the one compiling (if any) is done, so that no work
        outlives the batch."""
        self._stop.set()
        for t in self._threads:
            t.join()


def least_bucket(B: int, placement: Placement) -> int:
    """The least lane bucket of a batch started on B lanes.  Each bucket is a program of
    4-6 s to compile on 2 CPU cores, and a tail of a few members costs about as much on 64
    lanes as on 16 (256 members: first call 35 -> 23 s with (256, 128, 64) instead of down
    to 16, warm 2.0-2.2 s either way)."""
    return lane_bucket(min(max(MIN_GATHERED, B // 4), MAX_GATHERED), placement.n)


def _tail_buckets(B: int, placement: Placement) -> list[int]:
    """The lane buckets the tail of a batch started on B lanes can be gathered into."""
    least = least_bucket(B, placement)
    out, b = [], B // 2
    while b >= least and b >= placement.n:
        out.append(b)
        b //= 2
    return out


def run_rounds(st: Static, pool: Pool, n_members: int, lanes: int, done, placement: Placement,
               passes_per_round: int | None = PASSES_PER_ROUND) -> RoundStats:
    """Estimate members 0..n_members-1 of the pool on ``lanes`` lanes; ``done(member, solution)``
    for each, once the round after the one it finished in is dispatched (or at the end).
    ``passes_per_round=None``: one round, every lane to the slowest's end."""
    queue = list(range(n_members))[::-1]
    B = lanes
    member = np.full(B, -1)
    for slot in range(min(B, n_members)):
        member[slot] = queue.pop()
    stats = RoundStats(members=n_members, lane_buckets=(B,))
    least = least_bucket(B, placement)
    progress = _begin(st, pool, placement.per_lane(member))
    fresh = np.zeros(B, bool)
    start = np.zeros(B, np.int64)  # each lane's pass count at the round's start
    budget = np.int64(passes_per_round if passes_per_round else 2 ** 30)
    # One device in one process only: programs that run collectives must run in the same order
    # on every device and process, which a second thread would not keep.
    tail = passes_per_round is not None and placement.mesh is None and jax.process_count() == 1
    ahead = _Ahead(st, pool, _tail_buckets(B, placement) if tail else [], placement, budget)
    finished_before: list = []  # the solutions dispatched after the last round, handed over while this one runs
    try:
        while (member >= 0).any():
            ahead.wait(B)
            progress = _advance(st, pool, placement.per_lane(member), placement.per_lane(fresh), progress, budget)
            _hand_over(finished_before, done, placement)
            live = member >= 0
            passes, finished = placement.host((progress.passes, progress.finished))
            stats.rounds += 1
            stats.lane_passes += B * int(np.max(passes[live] - start[live]))
            finished = np.flatnonzero(finished & live)
            finished_before = _report(st, pool, progress, member, finished, placement)
            if finished.size:
                stats.member_passes += int(passes[finished].sum())
                member[finished] = -1
            start = passes.copy()
            fresh = np.zeros(B, bool)
            free = np.flatnonzero(member < 0)[: len(queue)]
            for slot in free:
                member[slot], fresh[slot], start[slot] = queue.pop(), True, 0
            if not queue and B > placement.n:
                # each device keeps its own members: the bucket holds the most any device has
                most = int((member >= 0).reshape(placement.n, -1).sum(axis=1).max())
                B2 = max(lane_bucket(most * placement.n, placement.n), least)
                if B2 * SHRINK <= B:
                    slots, local, _ = _device_slots(member >= 0, placement.n, B2 // placement.n, pad="others")
                    progress = placement.lanes(_gather(progress, placement.per_lane(local), placement.mesh))
                    member, fresh, start, B = member[slots], fresh[slots], start[slots], B2
                    stats.lane_buckets += (B,)
    finally:
        ahead.close()
    _hand_over(finished_before, done, placement)
    return stats


def _hand_over(finished: list, done, placement: Placement) -> None:
    """``done(member, solution)`` for the solutions in ``finished`` (see :func:`_report`).  It
    runs after the next round is dispatched: the host's work on the results (and the
    caller's) then overlaps that round's computation."""
    for members, sol in finished:
        sol = placement.host(sol)
        for j, m in members:
            done(m, jax.tree_util.tree_map(lambda a, j=j: a[j], sol))


def _device_slots(want, n: int, size: int, pad: str):
    """``size`` lanes of each of the n devices, from its own: first those where ``want``, then
    (``pad="others"``) its other lanes or (``pad="first"``) its first wanted one again.  Returns
    the lanes as global slots and as each device's local indices, device after device, and
    which of them are wanted ones (not padding)."""
    b = want.size // n
    slots, wanted = [], []
    for d in range(n):
        mine = np.arange(d * b, (d + 1) * b)
        chosen = mine[want[mine]][:size]
        filler = mine[~want[mine]] if pad == "others" else np.full(size, chosen[0] if chosen.size else mine[0])
        slots.append(np.concatenate([chosen, filler])[:size])
        wanted.append(np.arange(size) < chosen.size)
    slots = np.concatenate(slots)
    return slots, slots - np.repeat(np.arange(n) * b, size), np.concatenate(wanted)


def _report(st, pool, progress, member, slots, placement) -> list:
    """The solutions of the members on ``slots``, dispatched, not fetched: a list of
    ([(row, member), ...], solutions).  They are formed at most FINISH_LANES[1] at a time,
    padded to a power of two, so that a few programs serve every lane bucket, whatever the
    number that finished.  Each device forms those of its own lanes: no lane's estimation
    moves between devices."""
    n = placement.n
    b = progress.passes.shape[0] // n
    left = np.zeros(n * b, bool)
    left[slots] = True
    cap = max(FINISH_LANES[1] // n, 1)
    out = []
    while left.any():
        most = int(left.reshape(n, b).sum(axis=1).max())
        F = min(_pow2(max(min(most, cap), -(-FINISH_LANES[0] // n))), _pow2(cap), b)
        chosen, local, real = _device_slots(left, n, F, pad="first")
        sub = _gather(progress, placement.per_lane(local), placement.mesh)
        sol = _finish(st, pool, placement.per_lane(np.maximum(member[chosen], 0)), sub)
        out.append(([(int(j), int(member[chosen[j]])) for j in np.flatnonzero(real)], sol))
        left[chosen[real]] = False
    return out
