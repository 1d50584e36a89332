"""The renderer: one OpenCL context and its kernel owners, reused for every frame."""
from __future__ import annotations

import dataclasses
import functools
import time
from typing import Callable, NamedTuple

import numpy as np

from .composite import Compositor, composite_plan, ray_shading
from .context import GPU
from .encode import FrameEncoder
from .gpu_scene import PackedScene, VOLUME_DTYPE, pack_scene
from .lod import choose as choose_lod
from .raytrace import RayTracer, traces_field
from .scene import Scene
from .segments import CloudView, SegmentImage, image_bolts, image_records, record_corners
from .settings import Frame, RenderSettings
from .sky import SkyBackground
from .sweep import LightSweep


class Method(NamedTuple):
    plan: Callable
    run: Callable
    grids: Callable  # (packed scene, settings) -> per volume, whether the method reads its grid


class Uploaded:
    """A scene on the device (Renderer.upload), still being built there: its volume records,
    concatenated density grids and occupancy (d_records, d_rho, d_occ), how many grids were
    kept from the previous upload, and rho_state: an object that is the same exactly while
    the grids' contents have not changed since an earlier upload. ready() waits for the
    device to have built them; occ() is the occupancy on the host (waiting first)."""

    def __init__(self, d_records, d_rho, d_occ, occ: np.ndarray, done, kept: int, rho_state, timings: dict,
                 start: float):
        self.d_records, self.d_rho, self.d_occ, self._occ = d_records, d_rho, d_occ, occ  # done: events
        self._done, self.kept, self.rho_state = done, kept, rho_state
        self._timings, self._start = timings, start

    def ready(self) -> None:
        """Wait for the upload's device work; the first call sets timings["upload"] (seconds
        from the frame's start)."""
        if self._done is not None:
            self._done[-1].wait()  # the marker after everything the upload enqueued
            self._done = None
            self._timings["upload"] = time.perf_counter() - self._start

    def occ(self) -> np.ndarray:
        """(total bricks,) uint8: the volumes' occupancy (Compositor.occupancy)."""
        self.ready()
        return self._occ


class Renderer:
    """Build once (context, programs, kernels), then ``render(scene, settings)`` per frame.

    device : see :func:`skyfire.render.context.choose_device` (None: PYOPENCL_CTX or the
    default CPU device).
    keep_unchanged : keep on the device what the previous frame computed from inputs that
    have not changed, and compute only the rest: the grids density providers built (while
    their key and box are the same), the volumes' occupancy, and the light sweep's result
    (while the grids, volumes, lights and sweep settings are the same, and for shading per
    voxel the camera position too). A still cloud under a moving sun costs its splat once;
    with the sun still too, a camera move costs only the compositing. The Frame's metadata
    says what was kept ("textures_kept": grids, "shadows_kept": the sweep). False computes
    everything every frame (what an animated cloud costs, as the benchmark measures)."""

    def __init__(self, device: str | None = None, keep_unchanged: bool = True):
        self.gpu = GPU(device)
        self.keep_unchanged = keep_unchanged
        # what the kept density buffer holds from the last upload: (buffer, {float offset:
        # (floats, provider key and box, its channels' places)}) for the grids that density
        # providers built there
        self._held = (None, {})
        # a new object whenever the density grids' contents may have changed
        self._rho_state = object()
        self._occupancy = (None, None, None)  # (rho state and records, d_occ, occ) of the last upload
        # (kept density buffer, scene layout, {float offset: (provider type, the state that
        # provider keeps of its place there: ChannelProvider.upload)}), new with the layout
        self._places = (None, None, {})
        self.sweep = LightSweep(self.gpu)
        self.sky = SkyBackground(self.gpu)
        self.compositor = Compositor(self.gpu)
        self.raytracer = RayTracer(self.gpu)
        self.segment_image = SegmentImage(self.gpu)
        # method registry: name -> its host-side planning (packed scene, settings) -> dict,
        # done while the device builds the textures, its run (packed scene, settings,
        # device buffers, plan, pixels, timings, aovs) -> (rgba, info, AOV layers or None),
        # and which grids it reads
        every = lambda packed, settings: [True] * len(packed.scene.volumes)
        self.methods = {"zbuffer": Method(self._zbuffer_plan, self._zbuffer, every),
                        "raytrace": Method(lambda packed, settings: {}, self._raytrace,
                                           lambda packed, settings: [not traces_field(v, settings.raytrace_density)
                                                                     for v in packed.scene.volumes])}

    @property
    def description(self) -> str:
        return self.gpu.description

    @functools.cached_property
    def encoder(self) -> FrameEncoder:
        """A frame's file encodings on this renderer's device (built when first asked)."""
        return FrameEncoder(self.gpu)

    def upload(self, packed: PackedScene, meanwhile=None, grids: list[bool] | None = None,
               timings: dict | None = None, start: float | None = None) -> "Uploaded":
        """The scene on the device (:class:`Uploaded`), enqueued: density providers (e.g.
        metaball particles) build their grid on the device, unless ``keep_unchanged`` and
        the same provider key and box built it at the same place last time; the occupancy
        is kept while the grids and the volume records are. meanwhile: a function run on
        the host while the device does that (its result is not returned here). grids: per
        volume, whether its grid is read (None: all are); a provider's grid that is not is
        not built (what the buffer held there is kept for a later frame), and its part of
        the occupancy is left undefined. timings, start: where Uploaded.ready() puts the
        upload's seconds since `start` (perf_counter; default now)."""
        import pyopencl as cl
        start = time.perf_counter() if start is None else start
        gpu = self.gpu
        d_records = gpu.to_device(packed.records if len(packed.records) else np.zeros(1, VOLUME_DTYPE))
        vols = packed.scene.volumes
        kept = 0
        # providers that build their grid's occupancy with it write it here; the compositor's
        # passes fill in the rest (used when the occupancy is recomputed, which every build is)
        d_occ = gpu.empty(max(1, int(packed.occ_offsets[-1])))
        written = set()
        if gpu.host_memory and len(vols) == 1 and vols[0].provider is None and vols[0].channel_names == ("density",):
            d_rho = gpu.wrap(vols[0].channels["density"])  # read where it is, not copied
        else:
            d_rho = gpu.kept("rho", 4 * max(packed.nfloats, 1))
            buffer, held = self._held
            holds = {}
            # which volume's channels go where: while it is the same, nothing but a volume's
            # own provider writes its places
            layout = tuple((int(o), tuple(sorted(places.items())), v.provider is None, v.channel_names)
                           for v, o, places in zip(vols, packed.offsets, packed.places))
            if self._places[:2] != (d_rho, layout):
                self._places = (d_rho, layout, {})
            places = self._places[2]
            for vi, (v, off, end, read) in enumerate(zip(vols, packed.offsets[:-1], packed.offsets[1:],
                                                         grids or [True] * len(vols))):
                off, size = int(off), int(end - off)
                at = {"density": off, **packed.places[vi]}
                if "density" not in v.channel_names and not places.get(("zeros", off)):
                    # no density: zeros where the kernels read it (once while the layout stands)
                    cl.enqueue_fill_buffer(gpu.queue, d_rho, np.float32(0.0), 4 * off, 4 * size)
                    places["zeros", off] = True
                if v.provider is None:
                    for name, grid in v.channels.items():
                        # the emission channel's components one grid after another
                        planar = np.ascontiguousarray(np.moveaxis(grid, -1, 0)) if grid.ndim == 4 else grid
                        cl.enqueue_copy(gpu.queue, d_rho, planar, dst_offset=4 * at[name])
                    continue
                if not read:
                    if buffer is d_rho and off in held:  # still there for a later frame
                        holds[off] = held[off]
                    continue
                w2i = v.world_to_index()
                key = v.provider.key() if self.keep_unchanged else None
                if key is not None:
                    # where every channel goes: a provider's other channels follow all the
                    # densities, so they move when other volumes come or go
                    holds[off] = (size, (key, w2i.tobytes()), tuple(sorted(at.items())))
                    if buffer is d_rho and held.get(off) == holds[off]:
                        kept += 1
                        continue
                writes = v.provider.writes_occupancy
                # the provider's own state of its places in d_rho, while the layout is the same
                if places.get(off, (None,))[0] is not type(v.provider):
                    places[off] = (type(v.provider), {})
                v.provider.upload(gpu, w2i, out=d_rho, offsets=at,
                                  occupancy=(d_occ, int(packed.occ_offsets[vi])) if writes else None,
                                  state=places[off][1])
                if writes:
                    written.add(vi)
            self._held = (d_rho, holds)
        if kept < len(vols) or not self.keep_unchanged:
            self._rho_state = object()
        occ_state = (self._rho_state, d_rho, packed.records.tobytes())
        reading = None
        if self._occupancy[0] != occ_state:
            d_occ = self.compositor.occupancy(packed, d_records, d_rho, d_occ, written)
            occ = np.empty(int(packed.occ_offsets[-1]), np.uint8)
            # there once the textures are; its event must live until then (PyOpenCL waits
            # for a transfer when the event of one into host memory is dropped)
            reading = cl.enqueue_copy(gpu.queue, occ, d_occ, is_blocking=False)
            self._occupancy = (occ_state, d_occ, occ)
        _, d_occ, occ = self._occupancy
        done = (reading, cl.enqueue_marker(gpu.queue))
        if meanwhile is not None:
            meanwhile()
        return Uploaded(d_records, d_rho, d_occ, occ, done, kept, self._rho_state,
                        {} if timings is None else timings, start)

    def render(self, scene: Scene, settings: RenderSettings | None = None,
               pixels: np.ndarray | None = None, aovs: bool = False) -> Frame:
        """Render one frame. pixels : optional (n, 2) float32 continuous pixel coordinates
        for "raytrace" only (the reference on a subset of rays); the Frame's rgba is then
        (n, 4). aovs : also the Frame's AOV layers (scatter, emission, transmittance,
        depth: render/settings.py, Frame)."""
        settings = settings or RenderSettings()
        if pixels is not None and settings.method != "raytrace":
            raise ValueError("a pixel subset is only for method 'raytrace'")
        timings = {}
        t = time.perf_counter()
        lod = None
        if settings.quality != "default" and settings.method == "zbuffer":
            scene, settings, lod = choose_lod(scene, settings)
            timings["lod"] = time.perf_counter() - t
            t = time.perf_counter()
        asked, bolts = settings, image_bolts(scene, settings) if settings.method == "zbuffer" and not aovs else []
        if bolts:
            drawn = [scene.volumes[i] for i in bolts]
            if len(bolts) == len(scene.volumes):
                rgba, info = self.segment_image.render(drawn, scene.camera, scene.background, timings)
                return self._frame(scene, settings, rgba, timings, {"textures_kept": 0, **info}, lod, pixels)
            # the others composited without the bolts, which are drawn into the image over them
            scene = dataclasses.replace(scene, volumes=[v for i, v in enumerate(scene.volumes) if i not in bolts])
            if settings.composite == "segments":
                settings = dataclasses.replace(settings, composite="auto")
        packed = pack_scene(scene)
        method = self.methods[settings.method]
        plan = {}  # the method's host-side planning, done while the device builds the textures
        up = self.upload(packed, lambda: plan.update(method.plan(packed, settings)), method.grids(packed, settings),
                         timings, t)
        # the method calls up.ready() (the upload's time) once it has enqueued what it can
        rgba, info, layers = method.run(packed, settings, up, plan, pixels, timings, aovs)
        up.ready()
        if bolts:
            rgba, seen = self._bolts_over(packed, up, drawn, rgba, timings)
            info = {**info, "bolts": "segments", "glow_scale": seen["glow_scale"]}
        return self._frame(scene, asked, rgba, timings, {"textures_kept": up.kept, **info}, lod, pixels,
                           layers)

    def _bolts_over(self, packed, up, bolts, rgba, timings):
        """Bolt volumes drawn into the composited image rgba of the scene `packed` (without
        them), each quadrature node's emission dimmed by the transmittance from the eye,
        swept through that scene's absorbing volumes with the eye as a point light
        (LightSweep.eye_transmittance). Returns the image and SegmentImage's metadata."""
        t = time.perf_counter()
        cam = packed.scene.camera
        d_t, where = self.sweep.eye_transmittance(packed, up.d_records, up.d_rho, up.occ(), cam.position,
                                                  record_corners(image_records(bolts)))
        self.gpu.queue.finish()
        timings["eye_sweep"] = time.perf_counter() - t
        absorbers = np.array(sorted(where.items()), np.int32).reshape(-1, 2)
        cloud = CloudView(np.ascontiguousarray(rgba, np.float32), up.d_records, d_t, absorbers)
        return self.segment_image.render(bolts, cam, packed.scene.background, timings, cloud)

    def _frame(self, scene, settings, rgba, timings, info, lod, pixels, layers=None) -> Frame:
        """The Frame of a rendered rgba: the sky added, the metadata."""
        if scene.sky is not None:  # the compositors composited over black (Scene: no background with a sky)
            t_sky = time.perf_counter()
            self.sky.add(rgba, scene.sky, scene.camera, pixels)
            timings["sky"] = time.perf_counter() - t_sky
        cam = scene.camera
        meta = {"method": settings.method, "settings": settings.as_dict(), "device": self.description,
                "camera": {"position": cam.position.tolist(), "look_at": cam.look_at.tolist(),
                           "up": cam.up.tolist(), "fov_y": cam.fov_y, "width": cam.width,
                           "height": cam.height}, **info}
        if lod is not None:
            meta["lod"] = lod
        timings["total"] = sum(timings.values())
        return Frame(rgba, timings, meta, layers or {})

    def _zbuffer_plan(self, packed, settings) -> dict:
        plan = composite_plan(packed, settings)
        self.sweep.prepare(packed, settings.shadow_spacing)
        return {"slices": plan, "ray_shaded": ray_shading(packed, settings, plan)}

    def _zbuffer(self, packed, settings, up, plan, pixels, timings, aovs):
        d_records, d_rho, d_occ = up.d_records, up.d_rho, up.d_occ
        slices, ray_shaded = plan["slices"], plan["ray_shaded"]
        d_shaded = self.gpu.kept("shaded", 16 * packed.nvox)
        # the sweep's host-side work while the device builds the textures (it waits for the
        # occupancy only when it shades per voxel)
        shadows_kept = self.sweep.run(packed, d_records, d_rho, d_shaded, packed.scene.camera.position, d_occ,
                                      up.occ, shade=not ray_shaded, shadow_spacing=settings.shadow_spacing,
                                      state=up.rho_state if self.keep_unchanged else None,
                                      multiple_scattering=settings.multiple_scattering,
                                      thick_voxels=settings.thick_voxels)
        up.ready()
        t = time.perf_counter()
        d_grid = d_shaded if not ray_shaded else self.sweep.transmittance(packed)
        if ray_shaded and settings.thick_voxels:
            d_grid = self.sweep.eye_weighted(packed, 0, d_records, d_rho, d_grid, packed.scene.camera.position, up.occ())
        # the compositor's host-side work while the device sweeps
        composite = self.compositor.prepare(packed, settings, slices, d_records, d_occ, up.occ(), d_grid, d_rho,
                                            ray_shaded, aovs)
        self.gpu.queue.finish()
        timings["sweep"] = time.perf_counter() - t
        t = time.perf_counter()
        rgba, info, layers = composite()
        timings["composite"] = time.perf_counter() - t
        return rgba, {**info, "shadows_kept": shadows_kept}, layers

    def _raytrace(self, packed, settings, up, plan, pixels, timings, aovs):
        up.ready()
        t = time.perf_counter()
        rgba, layers = self.raytracer.run(packed, settings, up.d_records, up.d_rho, up.occ(), pixels, aovs)
        timings["raytrace"] = time.perf_counter() - t
        return rgba, {}, layers
