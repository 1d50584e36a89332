"""Every numeric tolerance of the test suite, in one place, each with its reason.

float32 arithmetic carries about 6e-8 relative error per operation; a kernel and its
NumPy (float64) reference differ by sums of a few hundred such terms, hence 1e-4-level
relative tolerances for kernel-vs-reference comparisons.
"""

# Kernel against its NumPy reference (same algorithm, float32 vs float64): a few hundred
# accumulated float32 roundings plus the polynomial exp2 (2e-6 relative).
KERNEL_VS_REFERENCE_RTOL = 2e-4
KERNEL_VS_REFERENCE_ATOL = 1e-5

# Numerical quadrature of a phase function over the sphere (4096 x 8192 midpoint grid).
PHASE_INTEGRAL_ATOL = 1e-4

# Midpoint rule along eye rays with the source held constant over each step: relative
# error about (sigma_t * h)^2 / 24 for an exponential profile; tests use sigma_t * h <= 0.15
# (1e-3), plus the half-voxel clamp at faces; 0.3 % covers both.
SLAB_SINGLE_SCATTER_RTOL = 3e-3

# Transmittance and emission-only radiance of a homogeneous medium are integrated exactly
# per segment; only float32 and the polynomial exp2 remain.
HOMOGENEOUS_EXACT_RTOL = 2e-5

# The same homogeneous media composited by slices (shear-warp): the image is warped
# (bilinear) from intermediate pixels whose rays are up to one output pixel (about 1.1
# degrees in the analytic scenes) off the pixel's own ray, and a ray at angle theta crosses
# the slab on a path longer by 1 / cos(theta) - 1, 1.9e-4 at 1.1 degrees; interpolating
# between two such neighbours errs by at most that times the optical depth, and
# transmittance relatively by the same. The slab tests' optical depth is at most 6.
HOMOGENEOUS_SLICES_RTOL = 1.9e-4 * 6

# zbuffer against converged raytrace on the smooth test volume (relative RMS over the
# image's radiance). The sweep resamples the shadow buffer bilinearly every slice (shadow
# blur of about a voxel) and shades at voxel centres; documented bound: 2 %.
ZBUFFER_VS_RAYTRACE_RRMS = 0.02

# What "converged" means for the raytrace reference: halving both steps changes the image
# by less than this relative RMS.
RAYTRACE_CONVERGED_RRMS = 2e-3

# Float32 -> OpenEXR half -> float32 round trip: half keeps 11 significant bits, so a
# normal number (|x| >= 2**-14) is rounded to within half an ulp, 2**-11 relative; below
# that, half's subnormals are spaced 2**-24 apart, so the absolute error is at most 2**-25.
HALF_FLOAT_RTOL = 2.0 ** -11
HALF_FLOAT_ATOL = 2.0 ** -25

# zbuffer on optically thick voxels (optical depth per voxel ~1-2): shading at voxel
# centres and trapezoidal depth along the light are first order in the voxel size there
# (measured: 3.4 % at 48^3, 1.6 % at 96^3 on the test cloud). The bound documents that
# regime; resolve thick media more finely for the 2 % bound.
THICK_CLOUD_RRMS = 0.045

# zbuffer with a point light inside the medium: irradiance ~ 1/d^2 varies by orders of
# magnitude across the voxels next to the light, and the pyramid sweeps run at slopes up
# to 1 there; measured 0.59 % on the stability scene (light inside a 28^3 grid, behind the
# camera) since each pyramid starts at the light and carries its depth bicubically (3.0 %
# before, 3.4 % earlier). Bound: 2 %.
POINT_LIGHT_INSIDE_RRMS = 0.02


# zbuffer seen from inside a medium: every pixel looks through the deep interior, where
# transmittance toward the light has accumulated the most trapezoid and interpolation
# error (measured 2.05 % on the 28^3 stability scene, the same against raytrace at
# quarter-voxel steps). Bound: 3 %.
DEEP_INTERIOR_RRMS = 0.03

# Shading per eye ray (RenderSettings.shading "ray") against shading every voxel: the same
# light, but the voxel pass takes the phase at each voxel centre's view direction and the
# compositor interpolates the product, where shading per ray takes the ray's own direction.
# View directions of neighbouring voxels differ by about voxel / distance (0.01 rad on the
# 37-voxel test cloud), so the two differ at second order in that: measured over the five
# slice test views, 1e-5 to 2e-4 from the side and 1.5e-3 looking up into the forward peak
# of g = 0.8 (where the phase changes fastest with direction). Bound: 3e-3.
SHADING_PER_RAY_VS_VOXEL_RRMS = 3e-3

# A float64 value rounded to float32 (round to nearest) is within half an ulp: 2**-24
# relative; the blackbody table's rows against colour-science's conversion of the same
# temperatures differ by that plus float64 summation-order noise (1e-14 relative even
# where the XYZ -> RGB matrix cancels most of a component): 2**-23 covers both.
FLOAT32_ROUNDING_RTOL = 2.0 ** -23

# Linear interpolation of the physical blackbody table (2048 rows, 2.93 K apart) between
# rows: the error is h^2 / 8 times the curvature, about (c2 h / (lambda T^2))^2 / 8
# relative for Wien's exp(-c2 / (lambda T)): measured 5.0e-4 at 1000 K, 9.7e-5 at 1500 K
# (red, the fastest-changing channel). Bound above 1000 K: 6e-4.
BLACKBODY_INTERPOLATION_RTOL = 6e-4

# Central differences of a smooth field with step h err by h^2 / 6 times its third
# derivative: for the turbulence's fastest mode (k = 2 pi / 0.15 fireball radii) and
# h = 1e-4 that is 1e-8 * k^3 / 6 * its amplitude (~0.15): 1.5e-5 absolute, against
# gradients of order 5. Divergence relative to the mean gradient: bound 1e-5.
DIVERGENCE_FD_RTOL = 1e-5

# Jacobian determinant of a volume-preserving map by central differences (h = 1e-6,
# float64): rounding 1e-16 / 1e-6 per entry, summed over the determinant's terms.
VOLUME_PRESERVING_ATOL = 1e-8

# Point lights against the segments they stand for: both sum emission * length, the
# segments from their float32 emission (about 6e-8 relative rounding each) and the lights
# in float64 before that rounding; over a few hundred terms of one sign that stays
# below 1e-7 relative, so 1e-6 leaves room without hiding a lost segment (1/300).
SEGMENT_POWER_RTOL = 1e-6

# Midpoint samples for the mean of a lightning segment's instantaneous glow over a shutter
# interval, the reference for its closed-form average: the glow is smooth but for steps
# (a segment grown, a flash begun) of height <= 1 (a stroke's; leader steps are lower), and
# a step errs the midpoint mean by at most its height / samples; tests allow 3 steps.
SHUTTER_MIDPOINT_SAMPLES = 4000

# zbuffer at its default settings against a converged raytrace, on the small scenes of
# tests/test_accuracy_scenes.py (several boxes, lights and materials, both compositors): the
# accuracy budget users are promised (relative RMS over the image's radiance, background
# black so that no exact pixel dilutes it). The reference's steps are half a voxel; a
# quarter of a voxel changed it by at most 0.31 % on these scenes (most by under 0.05 %).
DEFAULT_SETTINGS_RRMS = 0.02

# raytrace against the closed form of single scattering from a point light in a thin
# homogeneous slab (the closed form neglects attenuation: optical depth at most 1e-3 along
# any path there): the midpoint rule over irradiance ~ 1 / d^2 errs by about
# (h^2 / 24) (6 / b^2) relative, 1e-3 for half-voxel steps (h = 0.016) at the closest
# approach b = 0.35; with the neglected attenuation, 3e-3.
THIN_MEDIUM_RAYTRACE_RTOL = 3e-3

# Not a tolerance but the target it checks (issue 21): multiple-scattering octaves with the
# fitted defaults must at least halve single scattering's relative RMS error against full
# multiple scattering (Mitsuba 3): measured 86 % -> 18 % on the marked test's blob (52
# pixels, 512 samples a pixel); the reference's own noise there (7 %) adds to both errors
# in quadrature, so it cannot make a model that fails the target pass (a = 0.4 fails it:
# 66 %).
MITSUBA_HALVING = 0.5
# ... and bring the total brightness within this factor of the reference's (single
# scattering is 0.16 of it on that blob, the fitted octaves 1.00; 0.98-1.09 on the fitted
# clouds, docs/multiscatter.md); the reference's noise moves the total by about 1 %.
MITSUBA_BRIGHTNESS_RATIO = 1.25

# A kernel's alpha is 1 - T in float32, T the product of a ray's segment transmittances: near
# T = 1 each is rounded to 6e-8 of 1 while the radiance those segments add is not, so at the
# silhouettes (alpha ~ 1e-7) radiance over alpha means nothing; a few hundred segments
# round alpha by at most 1e-6 absolute.
ALPHA_ROUNDING_ATOL = 1e-6

# Preetham's formulas against the same numbers worked by hand (a calculator, float64):
# only float64 rounding and the order of operations differ.
HAND_WORKED_RTOL = 1e-9

# The sun's direct normal light against ASTM G-173's direct + circumsolar spectrum at
# air mass 1.5 and its aerosol (AOD 0.084 at 500 nm): G-173 (SMARTS2, 1.42 cm of water,
# 0.34 cm of ozone, a 2.5 degree circumsolar ring, fine absorption lines) is not
# Preetham's model; measured 1.2 % apart in illuminance, and per 10 nm from 400 to 680 nm
# within 2.4 % but at 590 and 630 nm (6.3 % and 5.4 %: G-173's water and oxygen lines,
# which Iqbal's coarse tables leave out). Bounds: 3 % and 7 %.
SUN_VS_G173_ILLUMINANCE_RTOL = 0.03
SUN_VS_G173_SPECTRUM_RTOL = 0.07

# The luminous solar constant from ASTM G-173's extraterrestrial spectrum against Darula,
# Kittler and Gueymard (2005)'s 133.8 klx (from a newer spectrum): measured 0.5 % apart.
SOLAR_ILLUMINANCE_CONSTANT_RTOL = 0.01

# A frame's sky background (the model in float32: exp of arguments up to ~15, a few
# roundings of 6e-8 each) against the model in float64 along float64 eye rays, added to
# float32 pixels.
SKY_BACKGROUND_RTOL = 1e-5
SKY_BACKGROUND_ATOL = 1e-6

# The stability suite (skyfire.pipelines.stability, tests/test_stability.py): zbuffer at its
# default settings against each case's reference, small size (40 x 32 pixels, 28 voxels
# along the cloud's box). Measured (docs/accuracy.md, where zbuffer fails) plus a quarter;
# the clouds are metaball particles with noisy edges compared with raytrace of the particles
# themselves, so every case carries the grid's own error at 28 voxels (9-11 %, 2.4-2.7 % at
# twice the resolution). Relative RMS, or for "flux" cases the relative error of the image's
# total radiance.
STABILITY_RRMS = {
    "grazing-sun": 0.14,          # 11.1 %
    "diagonal-sun": 0.13,         # 10.5 %
    "sun-behind-camera": 0.12,    # 9.5 %
    # the rim lit by g = 0.9's forward peak is thinner than a voxel: 33 %, 8.2 % at 56 voxels
    "silver-lining": 0.40,
    # optical depth 18 to 36 per voxel: the light reaches a layer far thinner than a voxel;
    # each voxel's light seen through its skin (shade.h, eye_weighted_transmittance): 72 %,
    # 63 % at 56 voxels (black, 100 %, before); what is left is the sweep's depth where its
    # rays enter the box's sides between slices, and the composite's samples between a face's
    # voxels and the dark ones under them
    "thick-1000": 0.90,
    # at density 1e6 the light at every voxel centre is below a float's range: black
    "density-1e6": 1.0 + 1e-6,
    # 1.8 to 3.6 per voxel: 55 %, 48 % at 56 voxels (91 %, 72 % before the skin)
    "thick-100": 0.69,
    "thin-1e-4": 0.09,            # 6.8 %
    "subnormal-tails": 0.10,      # 8.0 %
    # flux of a line thinner than a voxel and a pixel: point samples of a box-filtered line
    # (1.2 %, 2.0 % at 56 voxels, where its voxels are smaller than the pixels)
    "lightning-channel": 0.03,
    # the grid's samples at voxel centres miss most of a particle a third of a voxel across
    # (31 %, 28 % at 56 voxels): only raytrace of the particles sees them whole
    "sub-voxel-particles": 0.36,
    "camera-inside": 0.10,        # 7.5 %
    "camera-near": 0.11,          # 8.6 % (78 % before the composite kept samples on the far side)
    "camera-far": 0.11,           # 8.6 %
    "sixteen-lights": 0.14,       # 11.1 %
    # a lamp in view inside the cloud: irradiance 1 / d^2 across voxels next to it, 56 %,
    # 21 % at 56 voxels
    "point-light-inside": 0.65,
    # the explosion volume type at 0.7 s (its default material): the black body's steep
    # table at the temperature interpolated between voxel centres, against the particles'
    # own temperature: 29.2 %, 9.3 % at 56 voxels (docs/explosion.md)
    "explosion": 0.37,
}

# Temporal stability: the largest frame-to-frame change of zbuffer's error over the median
# of the 8 steps around it (stability.popping), on the cloud orbited across the slice
# compositor's axis switch in 48 half-degree steps: 2.67 with the switch a step (5.0 %
# against 0.8-1.9 % a step elsewhere), 1.62 with the two axes blended across it (the largest
# step 2.6 %, where both axes' own composites change by 3-4 %). Bound: 2.
POPPING_RATIO = 2.0
# Frames 0.02 degrees of orbit either side of the slice compositor's axis switch, each the
# two axes' composites half and half (the blend's weights 0.49999 and 0.49999 of the other
# axis): measured 0.14 % apart, the orbit's own change over 0.02 degrees and float32
# compositing; 4.4 % with the axes switched outright. Bound: 0.5 %.
BLEND_SWITCH_RRMS = 0.005

# zbuffer against a converged raytrace on a small explosion at default settings
# (tests/test_explosion_render.py: 400 particles at 0.7 s, fire and soot together, the
# emission 45 % of the light): the sweep and compositing of the core bound, plus the black
# body's steep table (at 1700 K a 1 % error in temperature is 13 % in radiance) sampled at
# the compositor's planes and resampled by its warp; measured 0.83 % against the grid,
# 1.29 % against the particles, over the image with its sky (1.05 % and 1.77 % while the
# table was taken at the temperature interpolated between voxels, not at the voxels;
# the fireball's own light alone, on black, then: 3.5 % and 6.5 %). Bound: 2 % (an
# emission 10 % too bright failed it, 2.4 %; 5 % did not). The error grows with the
# emission's share of the light: at 0.5 s (77 %) 2.2 % against the grid, 3.6 % against
# the particles (5.1 % and 4.8 % before); the paper's fireball at 96^3 is further off
# (docs/explosion.md).
EXPLOSION_ZBUFFER_VS_RAYTRACE_RRMS = 0.02

# The Catmull-Rom filter's twin (float64) on a quadratic field where every tap lies inside
# the grid: the filter reproduces quadratics exactly, so only float64 rounding of 64 taps
# remains (about 1e-15).
CUBIC_TWIN_EXACT_RTOL = 1e-12

# The same filter in the raytrace kernel (float32): an emission-only medium whose density
# is quadratic across the ray and constant along it, so the march's steps add one value
# and only float32 weights and sums remain (64 taps, a few hundred steps: about 1e-6).
CUBIC_FILTER_EXACT_RTOL = 2e-5

# Raytrace of a small explosion's splatted grid (400 particles, 0.4 s, 48^3) against
# raytrace of its particles (steps of half a voxel), with the Catmull-Rom filter: measured
# 2.61 % (trilinear 3.78 %, on the same frame; at quarter-voxel steps 2.67 / 3.86 %); the
# bound between them, so that the filter is what passes (with the kernel's cubic made
# trilinear, the test fails).
CUBIC_FILTER_EXPLOSION_RRMS = 0.03

# Quality "auto" (tests/test_lod.py): a box behind the camera between the sun and the cloud
# in view, swept for its shadow, leaves the cloud 0.21 of its light (measured); with the
# box not swept it would keep all of it. Bound: below 0.9 of the unshadowed frame's light.
SHADOWED_LIGHT_FRACTION = 0.9

# A bolt's emission channel summed over the grid (times the voxel's volume) against the
# channel's power, sum of intensity per length times length: each segment is drawn with a
# support of at least 2 voxels, where its sum over voxel centres is within 0.6 % of its
# integral whatever its place and direction (render/segments.py); a bolt's few hundred
# segments of every place and direction average that down: measured at most 4.7e-4 from
# 24^3 (voxels 12 times the channel's radius) to 256^3. Bound: 2e-3.
SEGMENT_ENERGY_RTOL = 2e-3

# The same with its glow: the glow's profile peaks over the core's width and is sampled by
# voxels up to twice its radius at 24^3: measured 0.85 % there, at most 5.6e-4 from 48^3
# on. Bound: 1.5 %.
GLOW_ENERGY_RTOL = 1.5e-2

# A bolt's image flux (radiance times pixel solid angle, summed) against the irradiance its
# segments give the camera (intensity times length over distance squared, summed): the
# voxels' sampling of each segment (above), the pixels' of the channel drawn at least a
# pixel wide (the same bound, 0.6 %), the far field's error in the reference
# ((size / distance)^2 of each segment, under 1e-4), and the warp's bilinear interpolation
# of the composite; measured at most 0.57 % (3 to 30 units away, 32^3 to 128^3, sub-pixel
# moves). Bound: 1.5 %.
BOLT_FLUX_RTOL = 1.5e-2
# A bolt drawn straight into the image (render/segments.py, SegmentImage) against a converged
# raytrace of its segments: the same j(x) integrated along each pixel's ray by Gauss-Legendre
# (exact for the core's polynomial profile, about 2e-4 for a glow on 6 nodes), the glows at
# fewer pixels added bilinearly (their peak, as wide as the core, sampled twice across).
# Measured with the glows at every pixel 0.006 % (tests: CAM); at 2 x 2 pixels 1.01 % (NEAR,
# a close-up mostly glow: the bilinear lookup); configs/lightning.toml 0.021 % and 0.155 % at
# 500x424 and 1600x1200 (glows at 1 and 2 x 2 pixels), where the grid by slices was 10.8 %
# off. Bound: 1.5 % (main before the glow was softened: 1.96 % at NEAR).
SEGMENT_IMAGE_VS_RAYTRACE_RRMS = 1.5e-2
# A record's line integral as segments_image takes it (render/reference.py,
# segment_line_integrals) against a fine midpoint rule of its profile along the ray, over
# rays from 2.4 away through its support, mostly across its axis: a core on 8 Gauss-Legendre
# nodes is exact where its ramp does not clamp (degree 13 along a ray): measured 3.3e-7; a
# glow on GLOW_NODES = 6 in v (smooth but for the ramp's C3 clamps) measured 1.7e-4 at glow
# radius over core width 5 and 1.2e-3 at 20 (4 nodes: 1.5e-3 and 1.2e-2; 8: 1e-5 and 3e-5).
SEGMENT_CORE_QUADRATURE_RRMS = 1e-5
SEGMENT_GLOW_QUADRATURE_RRMS = 3e-3

# A bolt behind a cloud against the cloud's own transmittance times the bolt behind the
# same cloud made transparent: the same samples along every ray, so only float32 rounding
# of the products along the rays (a few hundred): measured 2e-6. Bound: 2e-5.
DIMMING_RTOL = 2e-5

# The light a voxel of optical depth 25 on a thick medium's lit face sees through its skin
# (shade.h, eye_weighted_transmittance) against single scattering's closed form mu_l / (mu_l
# + mu_v): exact for a homogeneous medium (the light's log T linear) but for the entry mixed
# with the centre chord's by exp(-25) (measured: within 1e-5 at view cosines 1, 0.6, 0.3)
THICK_SKIN_RTOL = 1e-4

# A sun 0.02 degrees either side of the light sweep's switch of axes, its two sweeps blended
# half and half (render/sweep.py, sweep_blend): the frames barely differ (measured 0.035 %;
# 0.54 % with the axes switched outright, at 40x32 with 28 voxels)
SWEEP_SWITCH_RRMS = 0.001

# Merged particles (render/lod.py, merged) against the ones they replace, integrated on a
# lattice of the definition 2-4 points across each small particle (a midpoint rule):
# measured 1.4e-5 on the mass, 3.5e-5 on the spread
MERGED_MOMENTS_RTOL = 1e-3

# The heap seen from 60 units, its small particles merged (3000 -> about 480), against the
# same grid and settings with all of them: measured 0.03 % (the issue asks for the frame's
# tolerance, 5 % there). The merged particles barely show at that distance (without them
# at all: 0.004 %), so this bounds the merge's effect on the frame; their mass and spread
# are test_merged_particles_keep_their_mass_centre_and_spread's
MERGED_PARTICLES_RRMS = 0.005

# The octaves' sum tabulated (render/multiscatter.py, sum_table) against the sum itself: it
# is interpolated linearly in T over cells of a quarter of an octave of T (for T^c, at most
# c (1 - c) / 8 (1/4)^2 = 0.2 % relative) and in 64 cells of t = sign(mu) (1 - sqrt(1 -
# |mu|)) (about 0.2 % for lobes with g b^n up to 0.6: the fitted b's octaves of g 0.95).
# Measured at most 0.21 % for the phases and settings of the test (the fitted octaves on HG
# g = 0.95). Not for b near 1 with g > 0.8: the octaves' peaks stay too narrow for the
# table (22 % at the forward peak for b = 1, g = 0.95; docs/multiscatter.md).
OCTAVE_SUM_TABLE_RTOL = 3e-3

# A grid resampled (render/resample.py, each new voxel the mean of the old trilinear field
# over its cell) against closed forms: a linear ramp's cell means are its values at the new
# centres, and a mean preserved, exactly but for float32 rounding (measured 6e-8 .. 2e-7)
RESAMPLE_ATOL = 1e-5

# What a box filter leaves of a wave beyond the resampled grid's resolution (render/resample.py;
# test_down_sampled_grid_is_filtered): measured 0.016 of its amplitude (the old field's
# trilinear hats between the samples), against 0.57 for point samples at the new centres
RESAMPLE_ALIAS = 0.05

# The grids' fit (pipelines/lod_bench.py, fit_grid) on points made by a known model: least
# squares on exact data, stopped by scipy's default tolerances (measured 7e-11 of the
# predictions, and of the margin 1)
GRID_FIT_RTOL = 1e-6

# zbuffer's slice compositor with the Catmull-Rom filter (bicubic in the slices, 4 slices
# along the axis between them) against a converged raytrace of the same grid with the same
# filter: a small explosion (400 particles, 0.5 s, 48^3, 48x40) at pixels_per_voxel 4 and
# step 0.5 (planes between the voxel planes), measured 0.37 % (trilinear slices against
# trilinear raytrace 0.38 %: the compositor's own sampling); the two filters' raytraces
# differ by 2.0 %, and trilinear slices are 2.2 % from the cubic raytrace, so a compositor
# that reads the slices trilinearly fails by a factor 3.
CUBIC_SLICES_VS_RAYTRACE_RRMS = 0.0075
