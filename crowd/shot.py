"""The shot runner: a scene -> one arena of characters -> frames of simulated surfaces.

Per substep (ARCHITECTURE.md "One step, in order"), for all characters together:

1. every character's cycle is sampled at its local time ``offset + speed * t`` (tet frames were extended once
   per asset and cycle, :mod:`crowd.assets`), and the rest state follows its local shape (mid-substep);
2. the Newmark step with the colliders (posed at the substep), then two-way contact between characters
   (:class:`collision.BodyContact`);
3. the rigid layer on the stepped state (:mod:`crowd.rigid`): crowd-mode characters get their pose placed at
   their simulated centroid and best-fit orientation with matched momentum; secondary-mode characters keep
   the animation's own placement (their layout transform);
4. the target springs (implicit, per vertex), and the optional weak drive toward each character's layout
   position as a body acceleration for the next substep (separate from targeting).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cycles.sampling import sample_frames, sample_frames_and_velocities

from .assets import MIRROR, Asset, AssetCycle, load_asset, transformed_character
from .character import Character
from .config import ConfigError
from .rigid import place_animations, rigid_state, rigid_states
from .run_checks import (MAX_SUBSTEPS_PER_FRAME, check_frame_state, placement_overlap, run_failures, setup_failures,
                         substep_blowup, substep_culprit)
from .scene import CharacterConfig, Scene, scene_to_json

log = logging.getLogger("crowd.shot")


def _yaw(degrees: float) -> np.ndarray:
    t = math.radians(degrees)
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def instance_poses(instances, t: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """(pose [m], velocity [m/s]) (vertex_count, 3) of every instance at shot time t, in its own frame
    (:meth:`Instance.pose`), with one cycle sampling per cycle for all the instances that share it (a crowd of
    a few variants: a few samplings per substep, not one per character); an instance's values do not depend
    on which others are sampled with it."""
    groups: dict[int, list[int]] = {}
    for n, i in enumerate(instances):
        groups.setdefault(id(i.cycle), []).append(n)
    out: list = [None] * len(instances)
    for members in groups.values():
        c = instances[members[0]].cycle
        tau = np.array([instances[n].local_time(t) for n in members])
        q, u = sample_frames_and_velocities(c.tet_frames, tau, fps=c.fps, loop=c.loop, interpolation="catmull_rom")
        for k, n in enumerate(members):
            i = instances[n]
            out[n] = (q[k] @ i.linear.T, i.config.speed * (u[k] @ i.linear.T))
    return out


@dataclass(eq=False)
class Instance:
    """One character of the shot: its config, asset, (scaled/mirrored) character, cycle and body index."""

    config: CharacterConfig
    asset: Asset
    character: Character
    cycle: AssetCycle
    body: int
    linear: np.ndarray  # scale * mirror (3, 3)
    rotation: np.ndarray  # layout heading (3, 3)
    vertex_slice: slice
    tet_slice: slice
    #: The character's index in the shot (its global body index; ``body`` is its index in this rank's arena).
    index: int = 0
    #: Rotation (3, 3) of the last placement of the cycle pose (the layout heading until the first substep).
    placement_rotation: np.ndarray | None = None
    #: Painted parameters (:func:`character_paint`).
    paint: dict = dataclasses.field(default_factory=dict)

    def local_time(self, t: float) -> float:
        return self.config.offset + self.config.speed * t

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Cycle pose [m] and velocity [m/s] (vertex_count, 3) at shot time t, in the character's own frame."""
        return instance_poses([self], t)[0]

    def surface_detail(self, t: float) -> np.ndarray:
        """What the tets cannot show of the cycle's surface at shot time t, in its own frame (surface_count, 3):
        the authored surface minus the embedding of the extended tet pose (zero for conforming characters).
        Added back, rotated by the placement, to the simulated surface (detail transfer)."""
        c, tau = self.cycle, np.array([self.local_time(t)])
        surface = sample_frames(c.surface_frames, tau, fps=c.fps, loop=c.loop, interpolation="catmull_rom")[0]
        q = sample_frames(c.tet_frames, tau, fps=c.fps, loop=c.loop, interpolation="catmull_rom")[0]
        return (surface - self.character.surface_positions(q)) @ self.linear.T  # linear for the (scaled) cycle

    def placed_by_layout(self, q: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The animation's own global placement: the layout heading and position."""
        return q @ self.rotation.T + np.asarray(self.config.position), u @ self.rotation.T

    def rest_stretch(self, t: float, out: np.ndarray | None = None) -> np.ndarray:
        """Fp^-1 per tet (tet_count, 3, 3) at shot time t: authored frames blended linearly in time; written into
        ``out`` (tet_count, 3, 3) float64 when given (the same bits, without a new array per substep)."""
        c = self.cycle
        count = len(c.rest_stretch)
        u = self.local_time(t) * c.fps
        u = u % count if c.loop else min(max(u, 0.0), count - 1.0)
        first = int(math.floor(u))
        blend = u - first
        second = (first + 1) % count if c.loop else min(first + 1, count - 1)
        values = np.empty(c.rest_stretch[first].shape) if out is None else out
        if blend == 0.0:
            values[...] = c.rest_stretch[first]
        else:
            np.multiply(c.rest_stretch[first], 1.0 - blend, out=values)
            values += blend * c.rest_stretch[second]
        if self.linear[0, 0] < 0.0:  # mirrored: M Fp M
            values *= np.outer(np.diag(MIRROR), np.diag(MIRROR))
        return values


def _arena(instances) -> "Model":
    """The arena (a finalized :class:`fem.model.Model`) of ``instances`` in their order, each at its layout
    placement of frame 0, with its material and painted tet parameters."""
    from fem.materials import HardeningCorotated
    from fem.model import ModelBuilder

    builder = ModelBuilder()
    for instance in instances:
        s = instance.config.settings
        material = HardeningCorotated(youngs_modulus=s.youngs_modulus, poisson_ratio=s.poisson_ratio,
                                      density=s.density, hardening_strain=s.hardening_strain,
                                      hardening_factor=s.hardening_factor)
        q, _ = instance.pose(0.0)
        x0, _ = instance.placed_by_layout(q, np.zeros_like(q))
        builder.add_body(instance.character.mesh, material, name=instance.config.name, damping=s.damping,
                         positions=x0, tet_parameters={k: v for k, v in instance.paint.items()
                                                       if k not in ("rest_weight", "target_stiffness",
                                                                    "target_damping")})
    model = builder.finalize()
    serial = model.serial_tets and model.serial_vertices and model.serial_sums
    how = "every loop serial, a damping solve per launch" if serial else "parallel loops"
    log.info("arena: %s tets, %s vertices; %s", f"{model.tet_count:,}", f"{model.vertex_count:,}", how)
    return model


def scene_cache_dir(scene: Scene, cache_dir=None) -> Path:
    """Where a scene's meshes, libraries and extended cycles are cached: ``cache_dir`` when given, else the
    scene's ``[solver] cache`` relative to the scene file's folder."""
    root = Path(scene.path).parent if scene.path else Path(".")
    return Path(cache_dir) if cache_dir is not None else root / scene.solver.cache


def scene_asset(scene: Scene, key: str, edge_length, *, cache_dir=None) -> Asset:
    """The asset ``key`` as a scene names it (a library folder relative to the scene file), meshed at
    ``edge_length`` [m], from the scene's caches."""
    return load_asset(key, edge_length=edge_length, cache_dir=scene_cache_dir(scene, cache_dir),
                      where=f"{scene.path}: asset", base=Path(scene.path).parent)


def character_paint(character: Character, settings) -> dict:
    """The painted parameters of a character: {parameter: values}, per tet (tet_count,) for the material
    parameters and ``rest_weight``, per tet vertex (vertex_count,) for ``target_stiffness`` and
    ``target_damping`` (:data:`crowd.secondary.TET_PAINT` / ``VERTEX_PAINT``), after each brush and the
    surface-to-interior diffusion; {} when nothing is painted. ``character`` is the asset's own (brushes are in
    its rest frame); a scaled or mirrored instance has the same tets and vertices, so it takes the values."""
    from .secondary import PaintSpec, paint_character

    specs = {name: PaintSpec(brushes=brushes) for name, brushes in settings.paint}
    bases = {name: getattr(settings, name) if name != "rest_weight" else 1.0 for name in specs}
    return paint_character(character, bases, specs) if specs else {}


class Shot:
    """A built shot (arena, solver, colliders, contact), ready to :meth:`run`. Taichi must be initialised."""

    def __init__(self, scene: Scene, *, cache_dir=None, ranks=None):
        """ranks: the MPI ranks of the shot (:func:`crowd.distributed.world`); None: one process. On several
        ranks each builds the arena of the characters :func:`crowd.partition.partition` gives it."""
        from fem.solver import Solver

        from .distributed import LocalRanks
        from .resolve import build_colliders, resolve_characters

        started = time.perf_counter()
        self.scene = scene
        self.ranks = ranks if ranks is not None else LocalRanks()
        self.cache_dir = scene_cache_dir(scene, cache_dir)
        self.assets: dict[str, Asset] = {}
        configs = resolve_characters(scene, self._asset)
        cycles: dict[tuple, AssetCycle] = {}
        #: Every character of the shot, in the single-process arena layout (global body and slices).
        self.all_instances: list[Instance] = []
        v0 = t0 = 0
        for index, config in enumerate(configs):
            instance = self._instance(index, config, cycles, v0, t0)
            self.all_instances.append(instance)
            v0, t0 = instance.vertex_slice.stop, instance.tet_slice.stop
        #: The rank simulating each character (all 0 in one process).
        self.owner = np.zeros(len(configs), dtype=np.int64)
        owned = np.arange(len(configs))
        if self.ranks.size > 1:
            from .partition import partition

            parts = partition([c.position for c in configs], [i.character.mesh.tet_count for i in self.all_instances],
                              self.ranks.size)
            for rank, part in enumerate(parts):
                self.owner[part] = rank
            owned = parts[self.ranks.rank]
        #: This rank's characters (all of them in one process), with their body and slices in its arena.
        self.instances = []
        v0 = t0 = 0
        for body, index in enumerate(owned):
            g = self.all_instances[index]
            self.instances.append(dataclasses.replace(
                g, body=body, vertex_slice=slice(v0, v0 + g.vertex_slice.stop - g.vertex_slice.start),
                tet_slice=slice(t0, t0 + g.tet_slice.stop - g.tet_slice.start)))
            v0, t0 = self.instances[-1].vertex_slice.stop, self.instances[-1].tet_slice.stop
        self.model = _arena(self.instances)
        solver = scene.solver
        volume = None
        conserved = [i.body for i in self.instances if i.config.settings.volume]
        if conserved:
            from fem.volume import VolumeProjection

            volume = VolumeProjection(self.model, bodies=conserved)
        self.solver = Solver(self.model, gravity=solver.gravity, cfl=solver.cfl,
                             max_strain_per_step=solver.max_strain_per_step, volume=volume)
        if self.ranks.size > 1:  # the step's arena-wide branches are decided for the whole shot
            self.solver.agree = lambda flag: bool(self.ranks.max(float(bool(flag))))
        self.colliders = build_colliders(scene)
        self.contact = None
        if solver.contact and len(self.all_instances) > 1:
            if self.ranks.size == 1:
                from collision import BodyContact

                self.contact = BodyContact(self.model, friction=solver.contact_friction)
            else:
                from .distributed import DistributedContact

                self.contact = DistributedContact(_arena(self.all_instances), self.model, owned, self.owner,
                                                  self.ranks, friction=solver.contact_friction)
        self._fields = None
        self.build_seconds = time.perf_counter() - started

    def _instance(self, index: int, config: CharacterConfig, cycles: dict, v0: int, t0: int) -> "Instance":
        """The shot's character ``index`` at vertex v0 and tet t0 of the single-process arena."""
        asset = self._asset(config.settings.asset, config.settings.edge_length)
        key = (asset.key, config.settings.edge_length, config.cycle)
        if key not in cycles:
            cycles[key] = asset.cycle(config.cycle)
        character = transformed_character(asset.character, scale=config.scale, mirror=config.mirror,
                                          name=config.name)
        linear = config.scale * (MIRROR if config.mirror else np.eye(3))
        mesh = character.mesh
        instance = Instance(config, asset, character, cycles[key], index, linear, _yaw(config.heading),
                            slice(v0, v0 + mesh.vertex_count), slice(t0, t0 + mesh.tet_count), index=index)
        instance.paint = character_paint(asset.character, config.settings)  # brushes: the asset's rest frame
        return instance

    def _asset(self, key: str, edge_length) -> Asset:
        cache_key = f"{key}@{edge_length}"
        if cache_key not in self.assets:
            self.assets[cache_key] = scene_asset(self.scene, key, edge_length, cache_dir=self.cache_dir)
        return self.assets[cache_key]

    def resolved_json(self) -> dict:
        data = scene_to_json(self.scene)
        if data.get("path"):
            # Absolute, so what the scene names relative to itself (mesh colliders) resolves from the cache
            # wherever an export or preview runs.
            data["path"] = str(Path(data["path"]).resolve())
        data["resolved_characters"] = [
            {"name": i.config.name, "asset": i.config.settings.asset, "cycle": i.config.cycle,
             "offset": i.config.offset, "speed": i.config.speed, "mirror": i.config.mirror, "scale": i.config.scale,
             "position": list(i.config.position), "heading": i.config.heading, "mode": i.config.settings.mode,
             "tets": i.character.mesh.tet_count, "settings": scene_to_json(i.config.settings)}
            for i in self.all_instances]
        return data

    # -- the frame loop -------------------------------------------------------------------------------------

    def run(self, *, on_frame=None, on_checkpoint=None, checkpoint_every: int = 0, frame_start: int | None = None,
            frame_end: int | None = None, resume: dict | None = None) -> dict:
        """Simulate the shot's frames and return the summary.

        on_frame(index, rows, frame): per frame (index 0 = the first frame, before any step), rows per character
        (name, surface points, centroid, local deviation) and the frame's numbers (substeps, contacts, kinetic
        and elastic energy [J], wall seconds). on_checkpoint(index, checkpoint): every ``checkpoint_every``
        frames (0: never) after that frame, the whole simulation state (:meth:`_checkpoint`). resume: such a
        checkpoint of the same scene and frame range; the run continues after its frame and gives the same
        bits as the uninterrupted run.
        """
        shot = self.scene.shot
        first = shot.frame_start if frame_start is None else frame_start
        last = shot.frame_end if frame_end is None else frame_end
        model, solver = self.model, self.solver
        measuring = solver.step_loops.serial is None  # logs the way of the damping solves once chosen
        # One State and Control per Shot: the kernels are compiled for these fields, so a second run of the
        # same Shot compiles nothing.
        if self._fields is None:
            self._fields = (model.state(), model.control())
        state, control = self._fields
        control.reset()
        for i in self.instances:
            i.placement_rotation = None
        masses = model.host_mass
        stiffness = np.concatenate([i.paint.get("target_stiffness", np.full(i.character.mesh.vertex_count,
                                                                            i.config.settings.target_stiffness))
                                    for i in self.instances])
        damping = np.concatenate([i.paint.get("target_damping", np.full(i.character.mesh.vertex_count,
                                                                        i.config.settings.target_damping))
                                  for i in self.instances])
        control.set_targets(stiffness=stiffness, damping=damping)
        rest_weight = [i.paint.get("rest_weight") for i in self.instances]
        targets = np.zeros((model.vertex_count, 3))
        target_velocities = np.zeros((model.vertex_count, 3))
        velocities = np.zeros((model.vertex_count, 3))
        t_first = (first - shot.frame_start) / shot.fps
        for i in self.instances:
            q, u = i.pose(t_first)
            a, ua = i.placed_by_layout(q, u)
            s = i.vertex_slice
            if i.config.settings.mode == "crowd":
                # Global motion is simulated: the cycle's own rigid motion is not momentum; only its
                # deformation velocities and the configured initial velocity are.
                rigid = rigid_state(masses[s], a, ua)
                ua = ua - rigid.velocity - np.cross(rigid.angular_velocity, a - rigid.centroid)
            targets[s], target_velocities[s] = a, ua
            velocities[s] = ua + np.asarray(i.config.velocity)
        state.set(positions=targets, velocities=velocities)
        control.set_targets(positions=targets, velocities=target_velocities)
        stats = {"substeps": 0, "contacts": 0, "max_depth": 0.0, "deviation": np.zeros(len(self.instances)),
                 "start_centroids": np.array([rigid_state(masses[i.vertex_slice], targets[i.vertex_slice],
                                                          velocities[i.vertex_slice]).centroid
                                              for i in self.instances]),
                 "rest_time": None, "energy_start": None, "max_kinetic": 0.0}
        period = 1.0 / shot.fps
        start_index = 0
        if resume is None:
            # The rest state of the first frame, so its elastic energy (and the first substep count) is
            # measured against the pose the character is in, not against the mesh's rest shape.
            self._set_rest_state(control, t_first, rest_weight)
            stats["rest_time"] = t_first
            self._emit(on_frame, 0, t_first, state, control, targets, stats, {"substeps": 0, "contacts": 0})
        else:
            start_index = self._restore(resume, state, control, stats, rest_weight, targets,
                                        first=first, last=last)
        sim_started = time.perf_counter()
        for index, frame in enumerate(range(first + 1, last + 1), start=1):
            if index <= start_index:
                continue
            frame_started = time.perf_counter()
            t0 = t_first + (index - 1) * period
            stable = self._stable_dt(state, control)
            if not stable * MAX_SUBSTEPS_PER_FRAME >= period:  # also a NaN step: stop instead of hanging
                v = state.velocities()
                limits = [solver.cfl * float(model.host_tet_cfl_dt[i.tet_slice].min()) for i in self.instances]
                error = substep_blowup(self.instances, state.positions(), v, frame=frame, period=period,
                                       dt=stable, cfl_limits=limits)
                if self.ranks.size > 1:  # every rank stops here; the one holding the culprit names it
                    error.on_every_rank = True
                    scores = self.ranks.allgather(substep_culprit(self.instances, v, limits, period)[1])
                    blamed = int(np.argmax(scores))
                    if blamed != self.ranks.rank:
                        raise RuntimeError(f"rank {self.ranks.rank}: stopped at frame {frame} with the other ranks "
                                           f"(rank {blamed} names the character)") from error
                raise error
            substeps = max(1, math.ceil(period / stable - 1e-9))
            dt = period / substeps
            contacts = 0
            for k in range(substeps):
                t_start, t_mid, t_end = t0 + k * dt, t0 + (k + 0.5) * dt, t0 + (k + 1) * dt
                self._set_rest_state(control, t_mid, rest_weight)
                stats["rest_time"] = t_mid
                for collider in self.colliders:
                    collider.set_time(t_start)
                solver.step(state, state, control, dt, colliders=self.colliders, targets=False)
                if self.contact is not None:
                    found, depth = self._resolve_contact(state, dt)
                    contacts += found
                    stats["max_depth"] = max(stats["max_depth"], depth)
                x, v = state.positions_and_velocities()
                if not (np.isfinite(x).all() and np.isfinite(v).all()):  # before the rigid layer's SVDs
                    check_frame_state(self.instances, x, v, frame=frame)
                self._place(x, v, masses, t_end, targets, target_velocities)
                control.set_targets(positions=targets, velocities=target_velocities)
                solver.apply_targets(state, control, dt)
                self._drive(control, x, v, masses)
            check_frame_state(self.instances, *state.positions_and_velocities(), frame=frame)
            if measuring and solver.step_loops.serial is not None:
                measuring = False
                log.info("substeps: %s (measured in pairs of steps: serial %.2f times parallel in the median "
                         "pair; medians %.2f ms serial, %.2f ms parallel per CG iteration)",
                         "every loop serial, a damping solve per launch" if solver.step_loops.serial
                         else "parallel loops, a launch per CG iteration", solver.step_loops.median_ratio(),
                         *(1e3 * t for t in solver.step_loops.seconds_per_iteration()))
            if self.ranks.size > 1:  # the shot's numbers, not this rank's
                contacts, stats["max_depth"] = self.ranks.sum(contacts), self.ranks.max(stats["max_depth"])
            stats["substeps"] += substeps
            stats["contacts"] += contacts
            self._emit(on_frame, index, t0 + period, state, control, targets, stats,
                       {"substeps": substeps, "contacts": contacts, "started": frame_started})
            if on_checkpoint is not None and checkpoint_every and (index % checkpoint_every == 0) and frame < last:
                on_checkpoint(index, self._checkpoint(index, state, control, stats))
            done = index - start_index
            if index % 12 == 0 or frame == last:
                elapsed = time.perf_counter() - sim_started
                log.info("frame %d/%d: %.2f s/frame, %d substeps, ETA %.0f s", frame, last, elapsed / done,
                         stats["substeps"], elapsed / done * (last - frame))
        sim_seconds = time.perf_counter() - sim_started
        x = state.positions()
        end_centroids = np.array([rigid_state(masses[i.vertex_slice], x[i.vertex_slice],
                                              x[i.vertex_slice]).centroid for i in self.instances])
        frames = last - first + 1
        energy_end = self._energies(state, control)
        per_character = [
            {"name": i.config.name, "asset": i.config.settings.asset, "cycle": i.config.cycle,
             "mode": i.config.settings.mode, "tets": i.character.mesh.tet_count,
             "max_local_deviation": float(stats["deviation"][n]),
             "displacement": float(np.linalg.norm(end_centroids[n] - stats["start_centroids"][n]))}
            for n, i in enumerate(self.instances)]
        summary = {
            "shot": shot.name, "frames": frames, "frame_start": first, "frame_end": last, "fps": shot.fps,
            "characters": len(self.all_instances), "tets": self.all_instances[-1].tet_slice.stop,
            "vertices": self.all_instances[-1].vertex_slice.stop,
            "substeps": stats["substeps"], "contacts": stats["contacts"], "max_contact_depth": stats["max_depth"],
            "energy": {"start": stats["energy_start"], "end": energy_end, "max_kinetic": stats["max_kinetic"]},
            "resumed_after_frame": None if resume is None else first + start_index,
            "build_seconds": round(self.build_seconds, 3), "simulate_seconds": round(sim_seconds, 3),
            "seconds_per_frame": round(sim_seconds / max(frames - 1 - start_index, 1), 4),
            "per_character": per_character,
        }
        if self.ranks.size > 1:
            summary.update(self._gather_summary(per_character, sim_seconds))
        return summary

    def _gather_summary(self, per_character: list, sim_seconds: float) -> dict:
        """The per-character rows of every rank in shot order (each with its rank) and the exchange's cost."""
        c = self.contact
        mine = (self.ranks.rank, [i.index for i in self.instances], per_character,
                0 if c is None else c.exchanged_bytes, 0.0 if c is None else c.exchange_seconds,
                0 if c is None else c.cross_rank_substeps, sim_seconds, getattr(self.ranks, "bytes_sent", 0))
        gathered = self.ranks.gather(mine)
        if self.ranks.rank != 0:
            return {}
        rows = [None] * len(self.all_instances)
        for rank, indices, part, *_ in gathered:
            for index, row in zip(indices, part):
                rows[index] = {**row, "rank": rank}
        return {"per_character": rows, "mpi": {
            "ranks": self.ranks.size, "characters_per_rank": [len(g[1]) for g in gathered],
            "tets_per_rank": [int(sum(self.all_instances[k].character.mesh.tet_count for k in g[1]))
                              for g in gathered],
            "exchanged_bytes": int(sum(g[3] for g in gathered)),
            "exchange_seconds_per_rank": [round(g[4], 3) for g in gathered],
            "cross_rank_substeps": int(max(g[5] for g in gathered)),
            "simulate_seconds_per_rank": [round(g[6], 3) for g in gathered],
            "bytes_sent_per_rank": [int(g[7]) for g in gathered]}}

    def _energies(self, state, control) -> dict | None:
        """Total kinetic, elastic and gravitational energy [J] of the shot now: per body, summed in shot order
        (on several ranks the bodies are gathered first, so the sums are the single process's; None on ranks
        other than 0)."""
        e = self.solver.body_energies(state, control)
        if self.ranks.size > 1:
            gathered = self.ranks.gather(([i.index for i in self.instances], e))
            if self.ranks.rank != 0:
                return None
            whole = {name: np.zeros(len(self.all_instances)) for name in e}
            for indices, part in gathered:
                for name in whole:
                    whole[name][indices] = part[name]
            e = whole
        return {name: float(values.sum()) for name, values in e.items()}

    def _stable_dt(self, state, control) -> float:
        """The substep limit [s] of the whole shot (every rank's arena)."""
        if self.ranks.size == 1:
            return self.solver.stable_dt(state, control)
        limit, rate = self.solver.stable_dt_terms(state, control)
        return self.solver.stable_dt_of(self.ranks.min(limit), self.ranks.max(rate))

    def _resolve_contact(self, state, dt: float) -> tuple[int, float]:
        """Contact between characters after a substep: (contacts, deepest [m]) of this rank's characters."""
        if self.ranks.size == 1:
            found = self.contact.resolve(state, dt)
            return found, float(self.contact.max_depth)
        return self.contact.resolve(state, dt)

    def _global_layout(self, rank: int) -> list[tuple[slice, slice]]:
        """(local vertex slice, global vertex slice) of each character rank ``rank`` simulates, in its order."""
        out, v0 = [], 0
        for index in np.flatnonzero(self.owner == rank):
            g = self.all_instances[index].vertex_slice
            out.append((slice(v0, v0 + g.stop - g.start), g))
            v0 += g.stop - g.start
        return out

    def _checkpoint(self, index: int, state, control, stats) -> dict:
        """Everything the frame loop carries from one frame to the next, after frame ``index``: the tet
        state and the damping solves' warm starts (:meth:`fem.solver.Solver.damping_shares`; both in the
        kernel precision, so restoring is exact), the contacts predicted to stick
        (:meth:`fem.solver.Solver.stuck_contacts`), the weak drive's body accelerations, the placement
        rotations, the time of the rest state in the control, the step count and the summary's running
        numbers."""
        rotations = np.full((len(self.instances), 3, 3), np.nan)
        for n, i in enumerate(self.instances):
            if i.placement_rotation is not None:
                rotations[n] = i.placement_rotation
        shares = self.solver._cg
        checkpoint = {"index": index, "x": state.x.to_numpy(), "v": state.v.to_numpy(),
                      "share_position": shares.share_position.to_numpy(),
                      "share_velocity": shares.share_velocity.to_numpy(),
                      "stuck_contacts": self.solver.stuck_contacts().astype(np.uint8),
                      "body_acceleration": control.body_acceleration.to_numpy(), "placement_rotation": rotations,
                      "rest_time": float(stats["rest_time"]), "step_count": int(self.solver.step_count),
                      "substeps": int(stats["substeps"]), "contacts": int(stats["contacts"]),
                      "max_depth": float(stats["max_depth"]), "deviation": stats["deviation"].copy(),
                      "start_centroids": stats["start_centroids"].copy(),
                      "max_kinetic": float(stats["max_kinetic"]),
                      "energy_start": None if stats["energy_start"] is None else dict(stats["energy_start"])}
        if self.ranks.size == 1:
            return checkpoint
        # Several ranks: rank 0 assembles the single-process checkpoint (so any rank count can resume it).
        gathered = self.ranks.gather(checkpoint)
        if self.ranks.rank != 0:
            return None
        V, B = self.all_instances[-1].vertex_slice.stop, len(self.all_instances)
        whole = dict(checkpoint)
        per_vertex = ("x", "v", "share_position", "share_velocity")
        for key in per_vertex:
            whole[key] = np.zeros((V, 3), dtype=checkpoint[key].dtype)
        per_vertex += ("stuck_contacts",)
        whole["stuck_contacts"] = np.zeros(V, dtype=np.uint8)
        for key, shape in (("body_acceleration", (B, 3)), ("placement_rotation", (B, 3, 3)),
                           ("deviation", (B,)), ("start_centroids", (B, 3))):
            whole[key] = np.zeros(shape, dtype=checkpoint[key].dtype)
        for rank, part in enumerate(gathered):
            owned = np.flatnonzero(self.owner == rank)
            for local, glob in self._global_layout(rank):
                for key in per_vertex:
                    whole[key][glob] = part[key][local]
            for key in ("body_acceleration", "placement_rotation", "deviation", "start_centroids"):
                whole[key][owned] = part[key]
        return whole

    def _restore(self, checkpoint: dict, state, control, stats, rest_weight, targets, *, first: int,
                 last: int) -> int:
        """Load a :meth:`_checkpoint` into the loop's state; returns its frame index."""
        index = int(checkpoint["index"])
        if not 1 <= index < last - first:
            raise ValueError(f"resume: checkpoint after frame {first + index} is outside frames {first}..{last}")
        x, v = np.asarray(checkpoint["x"]), np.asarray(checkpoint["v"])
        whole = self.all_instances[-1].vertex_slice.stop
        if x.shape != (whole, 3) or v.shape != x.shape:
            raise ValueError(f"resume: checkpoint state has shape {x.shape}, the shot has "
                             f"({whole}, 3): the scene's characters changed")
        # Checkpoints written before the solves were warm-started have no shares: the run resumes with cold
        # solves, to the same tolerance, but not to the uninterrupted run's bits.
        shares = [np.asarray(checkpoint[key]) if key in checkpoint else np.zeros_like(x)
                  for key in ("share_position", "share_velocity")]
        if any(share.shape != x.shape for share in shares):
            raise ValueError(f"resume: checkpoint damping shares have shapes {[a.shape for a in shares]}, "
                             f"expected {x.shape} like its state")
        # Checkpoints written before contacts were predicted to stick have none: the run resumes as cold.
        stuck = np.asarray(checkpoint.get("stuck_contacts", np.zeros(len(x), np.uint8)))
        if stuck.shape != (len(x),) or not np.isin(stuck, (0, 1, 2)).all():
            raise ValueError(f"resume: checkpoint stuck_contacts: expected {len(x)} values of 0, 1 or 2 (one per "
                             f"vertex), got shape {stuck.shape}")
        if self.ranks.size > 1:  # the single-process checkpoint: this rank's characters' parts of it
            layout = self._global_layout(self.ranks.rank)
            x = np.concatenate([x[glob] for _, glob in layout])
            v = np.concatenate([v[glob] for _, glob in layout])
            shares = [np.concatenate([share[glob] for _, glob in layout]) for share in shares]
            stuck = np.concatenate([stuck[glob] for _, glob in layout])
            owned = [i.index for i in self.instances]
            checkpoint = {**checkpoint, **{key: np.asarray(checkpoint[key])[owned] for key in
                                           ("body_acceleration", "placement_rotation", "deviation",
                                            "start_centroids")}}
        state.x.from_numpy(x.astype(state.x.to_numpy().dtype))
        state.v.from_numpy(v.astype(state.v.to_numpy().dtype))
        self.solver.set_damping_shares(state, np.stack(shares), stuck_contacts=stuck.astype(np.uint8))
        acc = np.asarray(checkpoint["body_acceleration"])
        control.body_acceleration.from_numpy(acc.astype(control.body_acceleration.to_numpy().dtype))
        for i, rotation in zip(self.instances, np.asarray(checkpoint["placement_rotation"])):
            i.placement_rotation = None if np.isnan(rotation).any() else rotation
        self._set_rest_state(control, float(checkpoint["rest_time"]), rest_weight)
        self.solver.step_count = int(checkpoint["step_count"])
        for key in ("substeps", "contacts"):
            stats[key] = int(checkpoint[key])
        stats["max_depth"] = float(checkpoint["max_depth"])
        stats["rest_time"] = float(checkpoint["rest_time"])
        stats["max_kinetic"] = float(checkpoint["max_kinetic"])
        stats["deviation"] = np.asarray(checkpoint["deviation"], np.float64).copy()
        stats["start_centroids"] = np.asarray(checkpoint["start_centroids"], np.float64).copy()
        stats["energy_start"] = None if checkpoint["energy_start"] is None else dict(checkpoint["energy_start"])
        return index

    def _set_rest_state(self, control, t: float, rest_weight) -> None:
        values = getattr(self, "_rest_values", None)  # one buffer for every substep
        if values is None:
            values = self._rest_values = np.empty((self.model.tet_count, 3, 3))
        for i, weight in zip(self.instances, rest_weight):
            if not i.config.settings.rest_state:
                values[i.tet_slice] = np.eye(3)
            elif weight is None:
                i.rest_stretch(t, out=values[i.tet_slice])
            else:  # painted: blend in log space toward the identity
                from fem.rest_state import blend_rest_stretch

                values[i.tet_slice] = blend_rest_stretch(i.rest_stretch(t), weight)
        # Convex blends in time, mirror congruences and log-space powers of the cycles' rest stretches, which were
        # checked (finite, positive determinant) when computed or read from the cache: positive definite.
        control.set_rest_stretch_inverse(values, validate=False)

    def _place(self, x, v, masses, t: float, targets, target_velocities) -> None:
        """The rigid layer on the stepped state: targets and target velocities for every character, the crowd-mode
        ones placed all at once (:func:`crowd.rigid.place_animations`)."""
        poses = instance_poses(self.instances, t)
        crowd = []
        for n, (i, (q, u)) in enumerate(zip(self.instances, poses)):
            if i.config.settings.mode == "crowd":
                crowd.append(n)
            else:
                targets[i.vertex_slice], target_velocities[i.vertex_slice] = i.placed_by_layout(q, u)
        if not crowd:
            return
        rows, starts, yaw = self._rows_of(crowd)
        positions, velocities, rotations, _ = place_animations(
            masses[rows], x[rows], v[rows], np.concatenate([poses[n][0] for n in crowd]),
            np.concatenate([poses[n][1] for n in crowd]), starts, yaw_only=yaw)
        targets[rows], target_velocities[rows] = positions, velocities
        for n, rotation in zip(crowd, rotations):
            self.instances[n].placement_rotation = rotation

    def _rows_of(self, members: list[int]):
        """(rows: the arena rows of the instances ``members``, in order, a slice where they are one run; starts
        (k + 1,) of each instance in them; yaw-only flags (k,)), made once per set of instances."""
        key = tuple(members)
        layouts = self.__dict__.setdefault("_row_layouts", {})
        if key not in layouts:
            slices = [self.instances[n].vertex_slice for n in members]
            contiguous = all(a.stop == b.start for a, b in zip(slices, slices[1:]))
            rows = (slice(slices[0].start, slices[-1].stop) if contiguous
                    else np.concatenate([np.arange(s.start, s.stop) for s in slices]))
            starts = np.cumsum([0] + [s.stop - s.start for s in slices])
            yaw = np.array([self.instances[n].config.settings.orientation == "yaw" for n in members])
            layouts[key] = (rows, starts, yaw)
        return layouts[key]

    def _drive(self, control, x, v, masses) -> None:
        """Weak horizontal drive of crowd characters toward their layout position (a body acceleration), all
        driven characters in one rigid-state call and one upload."""
        driven = [n for n, i in enumerate(self.instances) if i.config.settings.mode == "crowd"
                  and (i.config.settings.drive_stiffness or i.config.settings.drive_damping)]
        if not driven:
            return
        rows, starts, _ = self._rows_of(driven)
        rigid = rigid_states(masses[rows], x[rows], v[rows], starts)
        settings = [self.instances[n].config.settings for n in driven]
        stiffness = np.array([[s.drive_stiffness] for s in settings])
        damping = np.array([[s.drive_damping] for s in settings])
        error = np.array([self.instances[n].config.position for n in driven], dtype=np.float64) - rigid.centroid
        accel = stiffness * error - damping * (rigid.momentum / rigid.mass[:, None])
        accel[:, 1] = 0.0
        control.set_body_accelerations([self.instances[n].body for n in driven], accel)

    def _emit(self, on_frame, index: int, t: float, state, control, targets, stats, frame: dict) -> None:
        x = state.positions()
        rows = []
        for n, i in enumerate(self.instances):
            s = i.vertex_slice
            simulated = i.character.surface_positions(x[s])
            animated = i.character.surface_positions(targets[s])
            deviation = float(np.linalg.norm(simulated - animated, axis=1).max())
            rotation = i.rotation if i.placement_rotation is None else i.placement_rotation
            surface = simulated + i.surface_detail(t) @ rotation.T
            stats["deviation"][n] = max(stats["deviation"][n], deviation)
            centroid = rigid_state(self.model.host_mass[s], x[s], x[s]).centroid
            rows.append((i.config.name, surface, centroid, deviation))
        energy = self._energies(state, control)
        if self.ranks.size > 1:  # rank 0 writes the frame: every rank's rows, in shot order
            gathered = self.ranks.gather(([i.index for i in self.instances], rows))
            if self.ranks.rank != 0:
                return
            ordered = [None] * len(self.all_instances)
            for indices, part in gathered:
                for k, row in zip(indices, part):
                    ordered[k] = row
            rows = ordered
        if stats["energy_start"] is None:
            stats["energy_start"] = energy
        stats["max_kinetic"] = max(stats["max_kinetic"], energy["kinetic"])
        started = frame.pop("started", None)
        frame.update(kinetic_energy=energy["kinetic"], elastic_energy=energy["elastic"],
                     seconds=0.0 if started is None else time.perf_counter() - started)
        if on_frame is not None:
            on_frame(index, rows, frame)


def _run_info(checkpoint_every: int) -> dict:
    """What a cache records so that differences between runs can be explained."""
    import importlib.metadata as metadata
    import os
    import platform

    from fem import backend

    versions = {"python": platform.python_version()}
    for name in ("crowdsim", "taichi", "numpy", "h5py", "python-fcl", "cholespy"):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    cfg = backend.config()
    return {"versions": versions, "precision": cfg.precision, "arch": cfg.arch,
            "threads": int(cfg.threads or os.cpu_count() or 1), "checkpoint_every": int(checkpoint_every)}


def run_shot(scene: Scene, output=None, *, overwrite: bool = False, resume: bool = False,
             from_frame: int | None = None, cache_dir=None, frame_start=None, frame_end=None,
             obj: bool | None = None, ranks=None) -> dict:
    """Build and run a shot, writing ``shot.h5`` (flushed every frame, a checkpoint every
    ``scene.output.checkpoint_every`` frames), ``scene.resolved.json``, ``summary.json`` and with obj
    ``<name>_####.obj`` into the output folder. Returns the summary.

    resume: continue the interrupted run in the output folder from its last checkpoint. The scene, frame
    range and precision must be those of that run (checked through the cache's config hash); the result is
    the same, bit for bit on CPU, as a run that was never interrupted.

    from_frame: re-simulate the cache in the output folder from the checkpoint at or before this shot frame,
    with ``scene`` as it is now (edited settings allowed; the same characters, frame range and precision):
    the frames up to the checkpoint stay bit for bit, the later ones are simulated again as a new take
    (recorded in the cache's ``takes`` and ``frames/take``).

    ranks: the MPI ranks of the run (default :func:`crowd.distributed.world`: several under ``mpiexec``). On
    several ranks each simulates its characters and rank 0 writes the same outputs as one process would.
    """
    from . import outputs
    from .distributed import world
    from .shot_cache import ShotCacheWriter, config_hash, read_checkpoint

    if ranks is None:
        ranks = world()
        if ranks.size > 1:
            return _run_on_ranks(ranks, scene, output, overwrite=overwrite, resume=resume, from_frame=from_frame,
                                 cache_dir=cache_dir, frame_start=frame_start, frame_end=frame_end, obj=obj)

    if resume and overwrite:
        raise ValueError("--resume and --overwrite: choose one (resume continues the cache, overwrite replaces it)")
    if from_frame is not None and (resume or overwrite):
        raise ValueError("--from-frame: not with --resume or --overwrite (it re-simulates part of the cache)")
    resim = from_frame is not None
    folder_name = output if output is not None else scene.output.folder
    first = scene.shot.frame_start if frame_start is None else frame_start
    last = scene.shot.frame_end if frame_end is None else frame_end
    cache_path = Path(folder_name) / "shot.h5"
    if resume or resim:
        info = _check_resumable(cache_path, first, last)
        if resim and not first <= from_frame <= last:
            raise ValueError(f"--from-frame {from_frame}: expected a frame in {first}..{last}")
    shot = Shot(scene, cache_dir=cache_dir, ranks=ranks)
    if not (resume or resim):
        overlap = placement_overlap(scene.path, shot.all_instances, (first - scene.shot.frame_start) / scene.shot.fps)
        if overlap:
            raise ConfigError(overlap)
    resolved = shot.resolved_json()
    run_info = _run_info(scene.output.checkpoint_every)
    checkpoint = None
    if resume:
        if info["config_hash"] != config_hash(resolved):
            raise ValueError(f"{cache_path}: --resume: the scene differs from the one this cache was started "
                             f"with (config_hash); resume needs the same scene, or start over with --overwrite")
        if info["precision"] != run_info["precision"]:
            raise ValueError(f"{cache_path}: --resume: the cache was simulated in {info['precision']}, this run "
                             f"is {run_info['precision']}; use solver.precision = \"{info['precision']}\"")
        folder = Path(folder_name)
        if info["complete"]:
            summary_path = folder / "summary.json"
            if not summary_path.is_file():
                raise ValueError(f"{cache_path}: --resume: the run is complete; nothing to resume")
            log.info("%s: the run is complete; nothing to resume", cache_path)
            return json.loads(summary_path.read_text())
        checkpoint = read_checkpoint(cache_path)
        cache = ShotCacheWriter.reopen(cache_path)
        log.info("%s: resuming after frame %s", cache_path,
                 first + checkpoint["index"] if checkpoint is not None else "none (no checkpoint: from the start)")
    elif resim:
        if info["precision"] != run_info["precision"]:
            raise ValueError(f"{cache_path}: --from-frame: the cache was simulated in {info['precision']}, this "
                             f"run is {run_info['precision']}; use solver.precision = \"{info['precision']}\"")
        folder = Path(folder_name)
        _check_same_characters(cache_path, shot)
        checkpoint = read_checkpoint(cache_path, before=from_frame - first + 1)
        if checkpoint is None and from_frame > first:
            raise ValueError(f"{cache_path}: --from-frame {from_frame}: no checkpoint at or before that frame "
                             f"(checkpoints every {scene.output.checkpoint_every} frames; the cache has them after "
                             f"frames {_checkpoint_frames(cache_path)}); use --from-frame {first} to re-simulate all")
        after = -1 if checkpoint is None else int(checkpoint["index"])
        cache = ShotCacheWriter.reopen(cache_path)
        with setup_failures(folder, "the new take and scene.resolved.json"):
            take = cache.start_take(after, resolved)
            (folder / "scene.resolved.json").write_text(json.dumps(resolved, indent=2) + "\n")
        log.info("%s: take %d re-simulates frames %d..%d (frames up to %d kept)", cache_path, take,
                 first + after + 1, last, first + after)
    else:
        folder = outputs.prepare_output_folder(folder_name, overwrite=overwrite)
        characters = [{"name": i.config.name, "faces": i.character.surface_faces,
                       "rest_points": i.character.rest_surface, "asset": i.config.settings.asset,
                       "cycle": i.config.cycle, "mode": i.config.settings.mode} for i in shot.all_instances]
        with setup_failures(folder, "scene.resolved.json and shot.h5"):
            (folder / "scene.resolved.json").write_text(json.dumps(resolved, indent=2) + "\n")
            cache = ShotCacheWriter(folder / "shot.h5", characters=characters, fps=scene.shot.fps,
                                    frame_start=first, frame_end=last, scene_json=resolved, run_info=run_info)
    write_obj = scene.output.obj if obj is None else obj
    progress = {"writing": "the cache"}  # for the message of a full disk
    with run_failures(cache_path, folder, first, progress):
        with cache:
            def on_frame(index, rows, frame):
                progress["writing"] = f"frame {first + index}"
                cache.write_frame(index, rows, frame)
                if write_obj:
                    for (name, points, _, _), i in zip(rows, shot.all_instances):
                        outputs.write_obj(outputs.frame_path(folder, name, first + index, ".obj"), points,
                                          i.character.surface_faces)

            if ranks.size > 1:  # the other ranks wait for this to start simulating their characters
                ranks.bcast(("run", checkpoint, first, last))
                ranks.started = True
            summary = shot.run(on_frame=on_frame, on_checkpoint=cache.write_checkpoint,
                               checkpoint_every=scene.output.checkpoint_every, frame_start=first, frame_end=last,
                               resume=checkpoint)
        progress["writing"] = "summary.json"
        summary["take"] = cache.take
        summary["outputs"] = {"cache": "shot.h5", "scene": "scene.resolved.json", "summary": "summary.json"}
        tmp = folder / ".summary.json.tmp"
        tmp.write_text(json.dumps(summary, indent=2) + "\n")
        tmp.replace(folder / "summary.json")
    return summary


def _run_on_ranks(ranks, scene: Scene, output, *, cache_dir=None, **options) -> dict | None:
    """:func:`run_shot` on several MPI ranks. Rank 0 checks, prepares and writes everything as one process
    would and tells the others when to start (and from which checkpoint); they simulate their characters.
    A rank that fails logs what failed and aborts the whole run (``MPI_Abort``): rank 0 has flushed every
    frame it wrote, so the cache stays readable and ``--resume`` continues it, on any rank count."""
    ranks.started = False
    try:
        if ranks.rank == 0:
            try:
                summary = run_shot(scene, output, cache_dir=cache_dir, ranks=ranks, **options)
            except BaseException as exc:
                if not ranks.started:  # the others are waiting to start: tell them to stop instead
                    ranks.bcast(("stop", f"rank 0: {exc}"))
                    raise
                raise
            if not ranks.started:  # nothing to simulate (a complete cache resumed)
                ranks.bcast(("done", None))
            return summary
        shot = Shot(scene, cache_dir=cache_dir, ranks=ranks)
        status = ranks.bcast(None)
        if status[0] == "done":
            return None
        if status[0] == "stop":
            raise SystemExit(2)  # rank 0 reports why
        _, checkpoint, first, last = status
        ranks.started = True
        shot.run(on_frame=None, on_checkpoint=lambda index, checkpoint: None,
                 checkpoint_every=scene.output.checkpoint_every, frame_start=first, frame_end=last,
                 resume=checkpoint)
        return None
    except SystemExit:
        raise
    except BaseException as exc:
        if not ranks.started or getattr(exc, "on_every_rank", False) or \
                getattr(exc.__cause__, "on_every_rank", False):
            raise  # every rank stops at the same point: each exits, rank 0 closing the cache
        log.error("rank %d of %d failed: %s: %s; stopping every rank (the cache keeps the frames written "
                  "so far; crowd run --resume continues it)", ranks.rank, ranks.size, type(exc).__name__, exc)
        ranks.abort(1)
        raise


def _check_same_characters(path: Path, shot: Shot) -> None:
    """A re-sim continues the cache's characters: the same names in the same order, with the same surfaces."""
    from .shot_cache import read_shot_cache

    cached = read_shot_cache(path)["characters"]
    now = {i.config.name: len(i.character.rest_surface) for i in shot.all_instances}
    was = {name: len(c["rest_points"]) for name, c in cached.items()}
    if list(now) != list(was) or now != was:
        raise ValueError(f"{path}: --from-frame: the scene's characters ({', '.join(now)}) are not the cache's "
                         f"({', '.join(was)}) with the same surfaces; a re-sim keeps the characters (start over "
                         f"with --overwrite)")


def _checkpoint_frames(path: Path) -> str:
    from .shot_cache import read_shot_cache

    shot = read_shot_cache(path)
    frames = [shot["frame_start"] + i for i in shot["checkpoints"]]
    return ", ".join(map(str, frames)) if frames else "none"


def _check_resumable(path: Path, first: int, last: int) -> dict:
    """The attributes of the cache to resume, after checking it exists and covers the same frames."""
    from .shot_cache import FORMAT
    from .surface_cache import open_cache

    if not path.is_file():
        raise FileNotFoundError(f"{path}: --resume: no shot cache to resume here (run without --resume first)")
    with open_cache(path, FORMAT, "shot cache") as f:
        attrs = {key: f.attrs.get(key) for key in ("frame_start", "frame_end", "complete", "config_hash",
                                                    "precision")}
    if (int(attrs["frame_start"]), int(attrs["frame_end"])) != (first, last):
        raise ValueError(f"{path}: --resume: the cache holds frames {attrs['frame_start']}..{attrs['frame_end']}, "
                         f"this run asks for {first}..{last}; resume with the same --frame-start/--frame-end")
    return {"complete": bool(attrs["complete"]), "config_hash": str(attrs["config_hash"]),
            "precision": str(attrs["precision"])}
