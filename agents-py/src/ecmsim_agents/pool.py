"""N envs spread over the live servers behind one endpoint (a router): one group per server.

The pool finds the servers with :func:`~ecmsim_agents.client.discover`, keeps those that host the
wanted split, refuses to mix servers whose split has different contents (its digest), spreads the
envs in proportion to each server's free capacity, and gives each group the index of its first
env (``env_offset``), so that a seed gives the same episodes however the envs are spread. Steps go
to all groups at once, from one thread per group, and the replies are joined in env order. When
a server goes away, its envs' episodes end as truncated (``info["server_lost"]``), and the envs
move to the live server with the most room at their next reset boundary, waiting up to ``grace``
seconds for one to appear (a restarted server, or the servers of a restarted router). Envs that had
to double up on a server go back to a server that joins again: the pool looks for one every
``rebalance_every`` seconds, in the background, and moves them at a step where none of their
episodes is at a boundary, ending those episodes as truncated (``info["moved"]``).
:class:`GroupPool` has :class:`~ecmsim_agents.client.Group`'s interface, so the environments take
either.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from .client import (
    RESET_INFO_KEYS,
    Client,
    ECMSimError,
    Group,
    NoServerError,
    ServerError,
    StepResult,
    TransportError,
    discover,
)


class PoolError(ECMSimError):
    """The servers behind the endpoint cannot make the pool asked for (digests, capacity)."""


def allocate(num_envs: int, capacities: Sequence[int]) -> list[int]:
    """Envs per server in proportion to ``capacities`` (largest remainder, ties to the first),
    never above a server's capacity; raises :class:`PoolError` when they cannot hold
    ``num_envs``."""
    total = sum(capacities)
    if num_envs > total:
        raise PoolError(f"{num_envs} envs asked for; the servers can host {list(capacities)} (= {total})")
    share = [num_envs * c / total for c in capacities]
    out = [int(s) for s in share]
    order = sorted(range(len(share)), key=lambda i: (-(share[i] - out[i]), i))
    for i in order[: num_envs - sum(out)]:
        out[i] += 1
    return out


def patiently(call: Callable[[], Any], grace: float, log: Callable[[str], None], what: str) -> Any:
    """``call()``, tried again for up to ``grace`` seconds while its server is gone (no answer, a
    transport error, or a restarted server that no longer knows the group): a call that creates
    what it uses, such as a validation run, goes on once a server is back."""
    deadline = time.monotonic() + grace
    while True:
        try:
            return call()
        except (TransportError, NoServerError, ServerError) as e:
            if isinstance(e, ServerError) and e.code != "unknown_group":
                raise
            if time.monotonic() >= deadline:
                raise NoServerError(f"{what}: no server answered within {grace:.0f} s ({e})") from e
            log(f"{what}: {e}; trying again for up to {deadline - time.monotonic():.0f} s")
            time.sleep(min(2.0, max(0.0, deadline - time.monotonic())))


def _names(names) -> str:
    """Server names for a message: each once, in first-seen order; ``none`` when there are none."""
    return ", ".join(dict.fromkeys(names)) or "none"


def _room(server: dict) -> int:
    """Envs one new group on ``server`` may have: its free envs, at most a group's limit."""
    return min(server["free_envs"], server["info"]["limits"]["max_envs_per_group"])


class GroupPool:
    """One env group on each live server that hosts ``split``, used as one group of ``num_envs``.

    Args:
        endpoint: A router (or a server) that the servers are connected to (None:
            ``$ECMSIM_ENDPOINT`` or the default).
        num_envs: N, over all servers.
        split: The split every server must host with the same digest.
        scenes: Named scenes instead of a split: every server must hold them, and the same scene
            set (its ``all`` digest).
        config_file: Zenoh JSON5 config (TLS, passwords) for every session.
        timeout: Seconds before a call fails.
        discover_timeout: Seconds to wait for the servers' tokens and ``info``.
        grace: Seconds a lost server's envs wait for a live server that can take them before
            :class:`NoServerError` (0: fail at once).
        rebalance_every: Seconds between looks for servers that joined (again) while envs double
            up on one server.
        log: Called with one line when the pool waits for a server or moves envs.
        **options: The rest of ``create`` (width, height, depth, max_steps, seed, autoreset, ...).

    Attributes are those of :class:`Group`, plus ``groups`` (one per server, in env order),
    ``servers`` (what :func:`discover` said of them), ``sizes``, ``lost_servers`` and ``moves``.
    """

    def __init__(
        self,
        endpoint: str | Sequence[str] | None,
        num_envs: int,
        split: str | None = "train",
        config_file: str | Path | None = None,
        timeout: float = 30.0,
        discover_timeout: float = 3.0,
        scenes: Sequence[str] | None = None,
        grace: float = 0.0,
        rebalance_every: float = 10.0,
        log: Callable[[str], None] | None = None,
        **options: Any,
    ):
        found = discover(endpoint, config_file, discover_timeout)
        if scenes:
            # Named scenes: every server must hold them all, and the same set (its `all` digest).
            wanted, what, key = set(scenes), f"scenes {list(scenes)[:3]}…", "all"
            hosting = [s for s in found if wanted <= {x["name"] for x in s["info"]["scenes"]}]
        else:
            what, key = f"split {split!r}", split
            hosting = [s for s in found if s["info"]["splits"].get(split)]
        if not hosting:
            seen = _names(f"{s['namespace']}/{s['server_id']}" for s in found)
            raise NoServerError(f"no live server behind {endpoint} hosts {what} (servers: {seen})")
        digests = {s["server_id"]: s["info"].get("split_digests", {}).get(key) for s in hosting}
        if None in digests.values() or len(set(digests.values())) > 1:
            named = ", ".join(f"{s['namespace']}/{s['server_id']}: {digests[s['server_id']]}" for s in hosting)
            raise PoolError(f"the servers' {what} differs (digests {named}); a pool needs the same scenes")
        caps = [_room(s) for s in hosting]
        sizes = allocate(num_envs, caps)
        self.servers = [s for s, n in zip(hosting, sizes, strict=True) if n > 0]
        self.sizes = [n for n in sizes if n > 0]
        self._endpoint, self._config_file, self._timeout = endpoint, config_file, timeout
        self._discover_timeout, self._what, self._key = discover_timeout, what, key
        self._digest = next(iter(digests.values()))
        self._where = {"scenes": list(scenes)} if scenes else {"split": split}
        self._options = options
        self._grace, self._log = grace, log or (lambda line: None)
        self._rebalance_every = rebalance_every
        self._next_probe = 0.0
        self._probe: Future | None = None  # a discovery in the background, looking for a home
        self._moving: tuple[int, dict] | None = None  # (slot, server) to move at a quiet step
        self._prefer: dict[int, dict] = {}  # slot → the server it is moving to
        self._rehomed: list[int] = []  # slots recreated after a loss, latest last: the first to move back
        self.groups: list[Group | None] = []
        self._clients: list[Client | None] = []
        self._last: list[StepResult | None] = []
        #: Servers that went away during the run (namespace/server_id), in order.
        self.lost_servers: list[str] = []
        # Slots lost during a reset: no step has reported their episodes as ended yet.
        self._unreported: set[int] = set()
        #: Envs moved back onto a server that joined again, one line each, in order.
        self.moves: list[str] = []
        self.closed = False
        try:
            offset = 0
            for s, n in zip(self.servers, self.sizes, strict=True):
                c, g = self._open(s, n, offset)
                self._clients.append(c)
                self.groups.append(g)
                self._last.append(None)
                offset += n
        except BaseException:
            self.close()
            raise
        first = self.groups[0]
        self.num_envs = num_envs
        self.scenes = first.scenes
        self.width, self.height, self.depth = first.width, first.height, first.depth
        self.depth_scale_mm, self.autoreset = first.depth_scale_mm, first.autoreset
        self.episode, self.intrinsics = first.episode, first.intrinsics
        self._starts = np.cumsum([0, *self.sizes])
        self._threads = ThreadPoolExecutor(max_workers=len(self.groups), thread_name_prefix="ecmsim-pool")
        self._prober = ThreadPoolExecutor(max_workers=1, thread_name_prefix="ecmsim-pool-probe")
        self._stepper = ThreadPoolExecutor(max_workers=1, thread_name_prefix="ecmsim-pool-step")
        self._inflight: Future | None = None

    def _open(self, server: dict, n: int, offset: int) -> tuple[Client, Group]:
        """A session and a group of ``n`` envs from ``offset`` on ``server``."""
        c = Client(self._endpoint, namespace=server["namespace"], config_file=self._config_file, timeout=self._timeout)
        try:
            g = c.create_group(n, env_offset=offset, **self._where, **self._options)
            if g.env_offset != offset:
                raise PoolError(f"server {server['server_id']} ignores env_offset (an older server): cannot pool it")
        except BaseException:
            c.close()
            raise
        return c, g

    def _fits(self, server: dict, n: int) -> bool:
        return server["info"].get("split_digests", {}).get(self._key) == self._digest and _room(server) >= n

    def _discover(self) -> list[dict]:
        """The live servers, or none while the endpoint cannot be reached (a router restarting)."""
        try:
            return discover(self._endpoint, self._config_file, self._discover_timeout)
        except NoServerError:
            return []

    def _replace(self, k: int) -> None:
        """Recreates slot ``k``'s envs, with the same ``env_offset``, on the server it is moving
        to, else on the live server with the most room, waiting up to ``grace`` seconds for one;
        :class:`NoServerError` when none appears."""
        n, first = self.sizes[k], int(self._starts[k])
        envs = f"envs {first}..{first + n - 1}"
        prefer = self._prefer.pop(k, None)
        deadline = time.monotonic() + self._grace
        waiting = False
        while True:
            found = [s for s in self._discover() if self._fits(s, n)]
            found.sort(key=lambda s: (prefer is None or s["server_id"] != prefer["server_id"], -s["free_envs"]))
            for best in found:
                try:
                    self._clients[k], self.groups[k] = self._open(best, n, first)
                except (TransportError, NoServerError):
                    continue  # gone again since it answered
                except ServerError as e:
                    if e.code != "limit_exceeded":  # full since it answered
                        raise
                    continue
                self.servers[k] = best
                self._unreported.discard(k)
                self._rehomed = [j for j in self._rehomed if j != k] + [k]
                if waiting:
                    self._log(f"pool: {envs} on {best['namespace']}/{best['server_id']} after the wait")
                return
            if time.monotonic() >= deadline:
                # A server that held two slots, or went away twice, is named once.
                lost = _names(self.lost_servers)
                waited = f" within {self._grace:.0f} s" if self._grace else ""
                raise NoServerError(
                    f"no live server behind {self._endpoint} can take the {n} {envs}{waited} "
                    f"({self._what}, digest {self._digest}); lost so far: {lost}"
                )
            if not waiting:
                self._log(f"pool: no live server can take {envs}; waiting up to {self._grace:.0f} s for one")
                waiting = True
            time.sleep(min(1.0, max(0.0, deadline - time.monotonic())))

    def _crowded(self) -> list[int]:
        """Live slots whose server holds another of this pool's slots (after a failover)."""
        ids = [None if g is None else self.servers[k]["server_id"] for k, g in enumerate(self.groups)]
        return [k for k, i in enumerate(ids) if i is not None and ids.count(i) > 1]

    def _look_for_homes(self) -> None:
        """While slots double up: every ``rebalance_every`` seconds a discovery in the background;
        a live server that holds none of the slots and has room for one becomes that slot's move."""
        if self._moving is not None or self._rebalance_every <= 0:
            return
        if self._probe is None:
            if self._crowded() and time.monotonic() >= self._next_probe:
                self._probe = self._prober.submit(self._discover)
            return
        if not self._probe.done():
            return
        found, self._probe = self._probe.result(), None
        self._next_probe = time.monotonic() + self._rebalance_every
        crowded = self._crowded()
        if not crowded:
            return
        k = next((j for j in reversed(self._rehomed) if j in crowded), crowded[-1])
        used = {self.servers[j]["server_id"] for j, g in enumerate(self.groups) if g is not None}
        homes = [s for s in found if s["server_id"] not in used and self._fits(s, self.sizes[k])]
        if homes:
            self._moving = (k, max(homes, key=lambda s: (s["free_envs"], s["server_id"])))

    def _move(self, k: int, p: StepResult) -> StepResult:
        """Slot ``k``'s step ``p`` ends its episodes (truncated, ``info["moved"]``); its group
        closes and its envs open on the chosen server at their next reset boundary."""
        _, home = self._moving
        self._moving = None
        old = self.servers[k]
        first, n = int(self._starts[k]), self.sizes[k]
        line = (
            f"envs {first}..{first + n - 1}: {old['namespace']}/{old['server_id']} → "
            f"{home['namespace']}/{home['server_id']}"
        )
        self.moves.append(line)
        self._log(f"pool: moving {line}")
        self._prefer[k] = home
        with contextlib.suppress(ECMSimError):
            self.groups[k].close()
        with contextlib.suppress(Exception):
            self._clients[k].close()
        self._clients[k], self.groups[k] = None, None
        info = {key: np.array(v) for key, v in p.info.items()}
        info["moved"] = np.ones(n, bool)
        out = StepResult(
            rgb=p.rgb, depth=p.depth, reward=p.reward, terminated=p.terminated,
            truncated=np.asarray(p.truncated) | ~np.asarray(p.terminated), info=info, timing=p.timing,
        )  # fmt: skip
        self._last[k] = out
        return out

    def _lose(self, k: int) -> None:
        """Slot ``k``'s server went away: its session is dropped, its envs wait for a new home."""
        s = self.servers[k]
        self.lost_servers.append(f"{s['namespace']}/{s['server_id']}")
        with contextlib.suppress(Exception):
            self._clients[k].close()
        self._clients[k], self.groups[k] = None, None

    def _cut_short(self, k: int) -> StepResult:
        """Slot ``k``'s reply when its server is gone mid-episode: the last frames, truncated,
        reward 0, ``info["server_lost"]`` set."""
        last = self._last[k]
        if last is None:
            raise NoServerError(f"{self.lost_servers[-1]} went away before the pool's first reset")
        n = self.sizes[k]
        info = {key: np.array(v) for key, v in last.info.items()}
        info["server_lost"] = np.ones(n, bool)
        info["moved"] = np.zeros(n, bool)
        return StepResult(
            rgb=np.array(last.rgb), depth=None if last.depth is None else np.array(last.depth),
            reward=np.zeros(n, np.float32), terminated=np.zeros(n, bool), truncated=np.ones(n, bool),
            info=info, timing={},
        )  # fmt: skip

    def __enter__(self) -> GroupPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _each(self, call) -> list:
        """``call(k, group)`` for every group at once; the results in group order, ``None`` for
        a group whose server went away (a transport error, or a restarted server that no longer
        knows the group)."""

        def guarded(k, g):
            try:
                return call(k, g)
            except (TransportError, NoServerError):
                return None
            except ServerError as e:
                if e.code == "unknown_group":
                    return None
                raise

        futures = [self._threads.submit(guarded, k, g) for k, g in enumerate(self.groups)]
        return [f.result() for f in futures]

    def _flagged(
        self, parts: list[StepResult | None], in_reset: bool = False, cut: dict[int, StepResult] | None = None
    ) -> list[StepResult]:
        """Parts with ``info["server_lost"]``; a missing part (its server gone) becomes the
        truncation of its slot, and the slot waits for its next reset boundary. ``cut``: slots
        whose truncation is reported now, as they are."""
        out = []
        for k, p in enumerate(parts):
            if cut and k in cut:
                out.append(cut[k])
                continue
            if p is None:
                self._lose(k)
                p = self._cut_short(k)
                if in_reset:
                    self._unreported.add(k)
            else:
                p.info["server_lost"] = np.zeros(self.sizes[k], bool)
                p.info["moved"] = np.zeros(self.sizes[k], bool)
                self._last[k] = p
            out.append(p)
        return out

    def _part(self, k: int, rows):
        return None if rows is None else rows[self._starts[k] : self._starts[k + 1]]

    def reset(
        self,
        mask: Sequence[bool] | np.ndarray | None = None,
        seed: int | None = None,
        scenes: Sequence[str] | None = None,
        episodes: Sequence[int] | None = None,
    ) -> StepResult:
        """:meth:`Group.reset` over the pool: ``mask`` has ``num_envs`` entries, ``scenes`` and
        ``episodes`` one per reset env, in env order."""
        m = np.ones(self.num_envs, bool) if mask is None else np.asarray(mask, bool).reshape(-1)
        if len(m) != self.num_envs:
            raise ValueError(f"mask has {len(m)} entries for {self.num_envs} envs")
        # The per-env lists follow the reset envs: cut them where each group's reset envs end.
        cuts = np.cumsum([0, *(int(m[self._starts[k] : self._starts[k + 1]].sum()) for k in range(len(self.groups)))])

        # A reset is the boundary at which a lost slot's envs move to another server.
        for k, g in enumerate(self.groups):
            if g is None:
                self._replace(k)

        def one(k, g):
            sub = None if mask is None else m[self._starts[k] : self._starts[k + 1]]
            names = None if scenes is None else list(scenes)[cuts[k] : cuts[k + 1]]
            eps = None if episodes is None else list(episodes)[cuts[k] : cuts[k + 1]]
            return g.reset(mask=sub, seed=seed, scenes=names, episodes=eps)

        return self._join(self._flagged(self._each(one), in_reset=True))

    def step(self, actions: np.ndarray) -> StepResult:
        """Steps every env (``[num_envs, 6]``), every server at once.

        Failover: when a server goes away, its envs' episodes end here as truncated, with
        ``info["server_lost"]``. At their next reset boundary they are recreated on the live
        server with the most room, keeping their ``env_offset``: with ``next_step`` autoreset at
        the next step, with ``same_step`` at once, with ``disabled`` at the ``reset`` that masks
        them (a step before that is ``needs_reset``, as for any ended env; a server found gone during a
        ``reset`` that started none of its envs' episodes ends them at the next step). When no server can take
        them within ``grace`` seconds, :class:`NoServerError` says so. A slot moving back onto a
        server that joined again ends its episodes the same way, with ``info["moved"]``.
        """
        a = np.asarray(actions).reshape(self.num_envs, 6)
        self._look_for_homes()
        fresh: dict[int, StepResult] = {}
        cut: dict[int, StepResult] = {}
        for k, g in enumerate(self.groups):
            if g is not None:
                continue
            if self.autoreset == "disabled":
                if k in self._unreported:
                    # Lost during a reset that did not start these envs' episodes: a reset's
                    # reply ends no episode, so this step is the one that ends them.
                    self._unreported.discard(k)
                    cut[k] = self._cut_short(k)
                    continue
                first, last = self._starts[k], self._starts[k + 1] - 1
                raise ServerError("needs_reset", f"envs {first}..{last} ended when their server went away")
            # next_step: the step after an end starts new episodes and ignores the actions.
            self._replace(k)
            fresh[k] = self.groups[k].reset()

        def one(k, g):
            if k in cut:
                return None
            return fresh[k] if k in fresh else g.step(self._part(k, a))

        parts = self._flagged(self._each(one), cut=cut)
        if self._moving is not None:
            k = self._moving[0]
            p = parts[k]
            # Quiet: no episode of the slot starts or ended on its own in this step.
            if self.groups[k] is None or self._moving[1]["server_id"] == self.servers[k]["server_id"]:
                self._moving = None
            elif p.final_envs is None and not p.info["reset"].any() and not (p.terminated | p.truncated).any():
                parts[k] = self._move(k, p)
        if self.autoreset == "same_step":
            parts = [
                self._same_step_restart(k, p) if (p.info["server_lost"] | p.info["moved"]).any() else p
                for k, p in enumerate(parts)
            ]
        return self._join(parts)

    def step_async(self, actions: np.ndarray) -> None:
        """Starts :meth:`step` in the background and returns at once; :meth:`step_wait` gets
        its result (failover included). One step may be in flight."""
        if self._inflight is not None:
            raise ECMSimError("the pool has a step in flight (call step_wait first)")
        self._inflight = self._stepper.submit(self.step, np.array(actions, copy=True))

    def step_wait(self) -> StepResult:
        """The result of the step :meth:`step_async` started (its error, if it failed)."""
        if self._inflight is None:
            raise ECMSimError("the pool has no step in flight (call step_async first)")
        inflight, self._inflight = self._inflight, None
        return inflight.result()

    def _same_step_restart(self, k: int, cut: StepResult) -> StepResult:
        """``same_step``: the step that ends the lost slot's episodes also starts new ones."""
        self._replace(k)
        new = self.groups[k].reset()
        self._last[k] = new
        n = self.sizes[k]
        info = dict(cut.info)
        info["reset"] = np.ones(n, bool)
        return StepResult(
            rgb=new.rgb, depth=new.depth, reward=cut.reward, terminated=cut.terminated, truncated=cut.truncated,
            info=info, final_envs=np.arange(n, dtype=np.uint32), final_rgb=cut.rgb, final_depth=cut.depth,
            timing=new.timing, reset_info={k: new.info[k] for k in RESET_INFO_KEYS},
        )  # fmt: skip

    def expert(self) -> np.ndarray:
        """The expert's actions for every env (float32 ``[num_envs, 6]``); zeros for envs whose
        server went away (their episodes have ended)."""
        parts = self._each(lambda k, g: None if g is None else g.expert())
        return np.concatenate(
            [p if p is not None else np.zeros((n, 6), np.float32) for p, n in zip(parts, self.sizes, strict=True)]
        )

    def close(self) -> None:
        """Closes every group and session (idempotent)."""
        self.closed = True
        for g in self.groups:
            if g is not None:
                with contextlib.suppress(ECMSimError):
                    g.close()
        for c in self._clients:
            if c is not None:
                c.close()
        self.groups, self._clients = [], []
        if hasattr(self, "_threads"):
            self._threads.shutdown(wait=False)
            self._prober.shutdown(wait=False, cancel_futures=True)
            self._stepper.shutdown(wait=True)

    def _join(self, parts: list[StepResult]) -> StepResult:
        """The groups' replies as one, in env order (final envs renumbered)."""
        cat = np.concatenate
        depth_finals = bool(parts) and parts[0].depth is not None
        finals = [
            (p.final_envs.astype(np.int64) + self._starts[k], p)
            for k, p in enumerate(parts)
            if p.final_envs is not None
        ]
        return StepResult(
            rgb=cat([p.rgb for p in parts]),
            depth=None if parts[0].depth is None else cat([p.depth for p in parts]),
            reward=cat([p.reward for p in parts]),
            terminated=cat([p.terminated for p in parts]),
            truncated=cat([p.truncated for p in parts]),
            info={k: cat([p.info[k] for p in parts]) for k in parts[0].info},
            final_envs=cat([e for e, _ in finals]).astype(np.uint32) if finals else None,
            final_rgb=cat([p.final_rgb for _, p in finals]) if finals else None,
            final_depth=cat([p.final_depth for _, p in finals]) if finals and depth_finals else None,
            reset_info=(
                {k: cat([p.reset_info[k] for _, p in finals]) for k in RESET_INFO_KEYS}
                if finals and all(p.reset_info is not None for _, p in finals)
                else None
            ),
            timing={k: max(p.timing.get(k, 0.0) for p in parts) for k in ("render_ms", "total_ms")},
        )
