"""Time cloud generation and the metaball splat on the default OpenCL device.

Prints the median of REPEATS runs after one warm-up run (program build, JIT, first-touch
of buffers) for: generating the paper's 75,290-particle cumulus (noise tile + placement),
and splatting it into 128^3- and 256^3-class grids (upload, binning and splat kernels, up
to the queue's finish; the output buffer is allocated per run, as a renderer frame does).

Run: ``python benchmarks/bench_splat.py [--repeats N]``.
"""
import argparse
import statistics
import time

from skyfire.phenomena import Cloud
from skyfire.render.context import GPU

GRIDS = [128, (128, 128, 128), 256, (256, 256, 256)]  # resolution: longest axis or (nx, ny, nz)


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    gpu = GPU()
    print(f"device: {gpu.description}")
    t = median_time(lambda: Cloud().base_particles(), args.repeats)
    cloud = Cloud()
    print(f"generate cumulus, {len(cloud.base_particles())} particles: {1e3 * t:7.1f} ms")
    for res in GRIDS:
        vol = cloud.volume(resolution=res)
        w2i = vol.world_to_index()
        grid = vol.density

        def run():
            grid.upload(gpu, w2i)
            gpu.queue.finish()

        t = median_time(run, args.repeats)
        nz, ny, nx = vol.shape
        print(f"splat into {nx}x{ny}x{nz} ({nx * ny * nz / 1e6:.1f} M voxels): {1e3 * t:7.1f} ms")


if __name__ == "__main__":
    main()
