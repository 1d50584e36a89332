"""A physical sky: the sun's colour and irradiance and the sky's radiance from the sun's
elevation and the air's turbidity (``[[lights]] type = "sky"``, :class:`SkyLight`).

Model: Preetham, Shirley and Smits 1999, "A practical analytic model for daylight"
(SIGGRAPH 99), its appendix:

- sky radiance: the Perez et al. (1993) distribution for the luminance Y and for each
  chromaticity x, y::

      F(theta, gamma) = (1 + A exp(B / cos theta)) (1 + C exp(D gamma) + E cos^2 gamma)
      Y(theta, gamma) = Y_z F(theta, gamma) / F(0, theta_s)     (x and y the same way)

  theta the view direction's angle from the zenith, gamma its angle from the sun, theta_s
  the sun's from the zenith; A..E linear in the turbidity T (PEREZ_SLOPE, PEREZ_OFFSET);
  the zenith luminance Y_z = (4.0453 T - 4.9710) tan chi - 0.2155 T + 2.4192 kcd/m^2 with
  chi = (4/9 - T/120)(pi - 2 theta_s), and the zenith chromaticities cubic in theta_s and
  quadratic in T (ZENITH_X, ZENITH_Y).
- the sun: the extraterrestrial spectrum (ASTM G-173, colour-science's table) times the
  transmittance of the air along the relative air mass m (Kasten and Young 1989): Rayleigh
  exp(-0.008735 lambda^-4.08 m), aerosols exp(-beta lambda^-1.3 m) with Angstrom's
  beta = 0.04608 T - 0.04586, ozone exp(-k_o l m) with l = 0.35 cm, mixed gases and 2 cm
  of water vapour (Iqbal 1983's absorption tables, as the paper gives them; lambda in
  micrometres), summed against the CIE 1931 colour matching functions at 1 nm.

Why Preetham rather than Hosek and Wilkie (2012): theirs is closer to measurement (low
suns, hazy skies, the horizon's colour at sunset, where Preetham's is too bright and too
pale: Zotti, Wilkie and Purgathofer 2007), but it is some 3,600 coefficients fitted to
their own path-traced atmosphere, data to ship and trust as given; Preetham's is a page
of formulas that the tests check against numbers worked by hand from the paper. A
Hosek-Wilkie radiance could take :func:`sky_Yxy`'s place behind the same interface.

Conventions. World +y is up. ``sun_azimuth`` is in degrees from +z toward +x, so the
direction toward the sun is ``(cos e sin a, sin e, cos e cos a)`` for elevation e,
azimuth a (azimuth 0 puts the sun in front of a camera looking along +z, back-lighting
what it sees). ``sun_elevation`` in [0, 90] degrees: the model has no twilight.
``turbidity`` in [2, 10] (2 a very clear sky, 3 clear, 6 hazy, 10 thick haze; below 2
the zenith luminance formula falls off, negative at noon for T = 1).

Units: photometric values times UNIT and ``scale``: radiance 1 = 10,000 cd/m^2,
irradiance 1 = 10,000 lux, so a clear noon sun is about 10 (the example configs' ~9) and
a clear noon sky's zenith about 0.5, in linear Rec.709 (XYZ by the space's matrix alone,
as render/blackbody.py does: no chromatic adaptation; the sky is blue and the noon sun a
little yellow next to D65 white). A black body's ``physical`` emission is in W/(sr m^2)
weighted by the colour matching functions: scale = 1 / (683 UNIT) = 14.6 puts the sky in
those units (a noon sun about 150).

Below the horizon: a Lambertian ground of ``ground_albedo`` lit by the sun and the sky,
radiance ``albedo (E_sun sin e + E_sky) / pi`` (E_sky the sky's irradiance on the
ground). The sun's disc is not drawn in the background: it is the DirectionalLight, of
no extent (a 0.53 degree disc would be some 10^5 times the sky's radiance).

What the renderer does with it (render/scene.py, Scene): the sun is a DirectionalLight of
the sun's irradiance (shadowed, like any); the sky and the ground scatter as the ambient
term, unshadowed, of :attr:`SkyLight.ambient`: their mean radiance over the sphere (the
fluence over 4 pi), which is the light an isotropic phase function scatters, and what any
phase function scatters averaged over view directions; and each pixel's background is
the radiance along its eye ray (kernels/sky.cl, :class:`SkyBackground`) times the transmittance through
the volumes, added after compositing (Renderer: the compositors composite over black).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .context import round_up

UNIT = 1e-4                # scene units per lux and per cd/m^2
LUMINOUS_EFFICACY = 683.0  # lm/W at 555 nm: XYZ in W/m^2 (CIE weighted) -> lux
OZONE_CM = 0.35            # l, ozone column (cm at NTP), Preetham's
WATER_CM = 2.0             # w, precipitable water (cm), Preetham's
ANGSTROM_ALPHA = 1.3       # aerosol wavelength exponent, Preetham's
TURBIDITY_RANGE = (2.0, 10.0)

# Perez coefficients A..E = slope * T + offset; rows Y, x, y (Preetham 1999, appendix A.2)
PEREZ_SLOPE = np.array([[0.1787, -0.3554, -0.0227, 0.1206, -0.0670],
                        [-0.0193, -0.0665, -0.0004, -0.0641, -0.0033],
                        [-0.0167, -0.0950, -0.0079, -0.0441, -0.0109]])
PEREZ_OFFSET = np.array([[-1.4630, 0.4275, 5.3251, -2.5771, 0.3703],
                         [-0.2592, 0.0008, 0.2125, -0.8989, 0.0452],
                         [-0.2608, 0.0092, 0.2102, -1.6537, 0.0529]])
# zenith chromaticity = [T^2, T, 1] @ M @ [theta_s^3, theta_s^2, theta_s, 1] (appendix A.2)
ZENITH_X = np.array([[0.00166, -0.00375, 0.00209, 0.0],
                     [-0.02903, 0.06377, -0.03202, 0.00394],
                     [0.11693, -0.21196, 0.06052, 0.25886]])
ZENITH_Y = np.array([[0.00275, -0.00610, 0.00317, 0.0],
                     [-0.04214, 0.08970, -0.04153, 0.00516],
                     [0.15346, -0.26756, 0.06670, 0.26688]])

# Absorption coefficients (per cm of absorber) against wavelength (nm), Iqbal 1983 pp.
# 127-130 as Preetham's appendix gives them; linear between, 0 outside.
OZONE_K = (
    [300, 305, 310, 315, 320, 325, 330, 335, 340, 345, 350, 355, 445, 450, 455, 460, 465, 470, 475, 480, 485,
     490, 495, 500, 505, 510, 515, 520, 525, 530, 535, 540, 545, 550, 555, 560, 565, 570, 575, 580, 585, 590,
     595, 600, 605, 610, 620, 630, 640, 650, 660, 670, 680, 690, 700, 710, 720, 730, 740, 750, 760, 770, 780,
     790],
    [10.0, 4.8, 2.7, 1.35, 0.8, 0.38, 0.16, 0.075, 0.04, 0.019, 0.007, 0.0, 0.003, 0.003, 0.004, 0.006, 0.008,
     0.009, 0.012, 0.014, 0.017, 0.021, 0.025, 0.03, 0.035, 0.04, 0.045, 0.048, 0.057, 0.063, 0.07, 0.075, 0.08,
     0.085, 0.095, 0.103, 0.11, 0.12, 0.122, 0.12, 0.118, 0.115, 0.12, 0.125, 0.13, 0.12, 0.105, 0.09, 0.079,
     0.067, 0.057, 0.048, 0.036, 0.028, 0.023, 0.018, 0.014, 0.011, 0.01, 0.009, 0.007, 0.004, 0.0, 0.0])
GAS_K = ([759, 760, 770, 771], [0.0, 3.0, 0.21, 0.0])
WATER_K = ([689, 690, 700, 710, 720, 730, 740, 750, 760, 770, 780, 790, 800],
           [0.0, 0.016, 0.024, 0.0125, 1.0, 0.87, 0.061, 0.001, 1e-5, 1e-5, 6e-4, 0.0175, 0.036])

QUADRATURE = (32, 64)  # (cos theta nodes, azimuths) of the sky's integrals over the hemisphere


def air_mass(elevation) -> np.ndarray:
    """Relative optical air mass at the sun's ``elevation`` (degrees; any shape): Kasten
    and Young 1989, 1 at the zenith, about 38 at the horizon."""
    z = 90.0 - np.asarray(elevation, np.float64)
    return 1.0 / (np.cos(np.radians(z)) + 0.50572 * (96.07995 - z) ** -1.6364)


def sun_transmittance(wavelength, elevation, turbidity) -> np.ndarray:
    """Transmittance of the air toward the sun (the module doc's product), wavelength in
    nm (any shape), elevation in degrees, turbidity >= 1 (1: no aerosols)."""
    lam = np.asarray(wavelength, np.float64)
    um = lam * 1e-3
    m = air_mass(elevation)
    beta = 0.04608 * turbidity - 0.04586
    k_o = np.interp(lam, *OZONE_K, left=0.0, right=0.0)
    k_g = np.interp(lam, *GAS_K, left=0.0, right=0.0)
    k_w = np.interp(lam, *WATER_K, left=0.0, right=0.0)
    return np.exp(-m * (0.008735 * um ** -4.08 + beta * um ** -ANGSTROM_ALPHA + k_o * OZONE_CM)
                  - 1.41 * k_g * m / (1.0 + 118.93 * k_g * m) ** 0.45
                  - 0.2385 * k_w * WATER_CM * m / (1.0 + 20.07 * k_w * WATER_CM * m) ** 0.45)


@functools.lru_cache(maxsize=1)
def _spectra() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(wavelengths (n,) nm, colour matching weights (n, 3) nm, the extraterrestrial
    spectral irradiance there (n,) W/(m^2 nm), XYZ -> linear Rec.709 (3, 3))."""
    import colour  # slow to import: only when the first sky is made
    from colour.plotting.datasets.astm_g_173 import DATA_ASTMG173_ETR

    from .blackbody import COLOUR_SPACES, _observer

    wl, weights = _observer()
    etr = np.interp(wl, np.fromiter(DATA_ASTMG173_ETR, float), np.fromiter(DATA_ASTMG173_ETR.values(), float))
    rgb = np.asarray(colour.RGB_COLOURSPACES[COLOUR_SPACES["rec709"]].matrix_XYZ_to_RGB, np.float64)
    return wl, weights, etr, rgb


def sun_xyz(elevation: float, turbidity: float) -> np.ndarray:
    """(3,) CIE XYZ irradiance of the sun on a surface facing it at the ground, W/m^2
    (colour-matching weighted; Y * 683 is lux)."""
    wl, weights, etr, _ = _spectra()
    return (etr * sun_transmittance(wl, elevation, turbidity)) @ weights


def zenith_Yxy(turbidity: float, theta_s: float) -> np.ndarray:
    """(3,) the zenith's luminance Y (kcd/m^2) and chromaticity x, y for the sun theta_s
    radians from the zenith (Preetham 1999, appendix A.2)."""
    t = turbidity
    chi = (4.0 / 9.0 - t / 120.0) * (np.pi - 2.0 * theta_s)
    Y = (4.0453 * t - 4.9710) * np.tan(chi) - 0.2155 * t + 2.4192
    tt, th = np.array([t * t, t, 1.0]), np.array([theta_s ** 3, theta_s ** 2, theta_s, 1.0])
    return np.array([Y, tt @ ZENITH_X @ th, tt @ ZENITH_Y @ th])


def perez(coefficients: np.ndarray, cos_theta, gamma) -> np.ndarray:
    """The Perez function F for (3, 5) coefficients (rows Y, x, y; columns A..E), at
    view directions cos_theta (> 0) from the zenith and gamma radians from the sun (any
    shape): (..., 3)."""
    A, B, C, D, E = (coefficients[:, i] for i in range(5))
    c = np.asarray(cos_theta, np.float64)[..., None]
    g = np.asarray(gamma, np.float64)[..., None]
    return (1.0 + A * np.exp(B / c)) * (1.0 + C * np.exp(D * g) + E * np.cos(g) ** 2)


def perez_terms(turbidity: float, theta_s: float) -> tuple[np.ndarray, np.ndarray]:
    """((3, 5) Perez coefficients A..E of Y, x, y; (3,) the zenith's Y, x, y over
    F(0, theta_s)) for the sun theta_s radians from the zenith: sky_Yxy's constants."""
    coefficients = PEREZ_SLOPE * turbidity + PEREZ_OFFSET
    return coefficients, zenith_Yxy(turbidity, theta_s) / perez(coefficients, 1.0, theta_s)


def sky_Yxy(turbidity: float, sun: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """(..., 3) luminance Y (kcd/m^2) and chromaticity x, y of the sky in unit
    ``directions`` (..., 3) at or above the horizon, the sun toward unit ``sun`` (3,)."""
    d = np.asarray(directions, np.float64)
    coefficients, zenith = perez_terms(turbidity, np.arccos(np.clip(sun[1], -1.0, 1.0)))
    # the horizon's limit: exp(B / cos theta) -> 0 (B < 0 for T >= 2)
    return zenith * perez(coefficients, np.maximum(d[..., 1], 1e-6), np.arccos(np.clip(d @ sun, -1.0, 1.0)))


def Yxy_to_xyz(Yxy: np.ndarray) -> np.ndarray:
    """(..., 3) CIE XYZ of (..., 3) luminance and chromaticity."""
    Y, x, y = Yxy[..., 0], Yxy[..., 1], Yxy[..., 2]
    return np.stack([x * Y / y, Y, (1.0 - x - y) * Y / y], axis=-1)


def _hemisphere() -> tuple[np.ndarray, np.ndarray]:
    """Unit directions (n, 3) over the upper hemisphere and their solid angles (n,) sr
    (Gauss-Legendre in cos theta, even in azimuth), summing to 2 pi."""
    nc, na = QUADRATURE
    u, w = np.polynomial.legendre.leggauss(nc)
    cos_t, w = 0.5 * (u + 1.0), 0.5 * w
    phi = (np.arange(na) + 0.5) * 2.0 * np.pi / na
    sin_t = np.sqrt(1.0 - cos_t ** 2)
    d = np.stack(np.broadcast_arrays(sin_t[:, None] * np.sin(phi), cos_t[:, None], sin_t[:, None] * np.cos(phi)),
                 axis=-1).reshape(-1, 3)
    return d, np.repeat(w * 2.0 * np.pi / na, na)


@dataclass
class SkyLight:
    """A physical sky (module doc): the sun, the sky's ambient light and the background.

    sun_elevation : degrees above the horizon, [0, 90].
    sun_azimuth : degrees from +z toward +x (world +y up).
    turbidity : the air's haze, [2, 10] (3: a clear day).
    ground_albedo : of the Lambertian ground below the horizon, [0, 1].
    scale : multiplies every value of the sky (radiance 1 = 10,000 cd/m^2 at scale 1).
    """

    sun_elevation: float = 45.0
    sun_azimuth: float = 0.0
    turbidity: float = 3.0
    ground_albedo: float = 0.2
    scale: float = 1.0
    type = "sky"

    def __post_init__(self):
        checks = (("sun_elevation", 0.0, 90.0), ("sun_azimuth", -np.inf, np.inf), ("turbidity", *TURBIDITY_RANGE),
                  ("ground_albedo", 0.0, 1.0), ("scale", 0.0, np.inf))
        for name, lo, hi in checks:
            v = getattr(self, name)
            number = isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool)
            if not (number and np.isfinite(v) and lo <= v <= hi):
                span = "a finite number" if np.isinf(lo) else f"in [{lo:g}, {hi:g}]" if np.isfinite(hi) else f">= {lo:g}"
                raise ValueError(f"'{name}' must be {span}, got {v!r}")
        e, a = np.radians(self.sun_elevation), np.radians(self.sun_azimuth)
        self.sun_direction = np.array([np.cos(e) * np.sin(a), np.sin(e), np.cos(e) * np.cos(a)])
        self._rgb = _spectra()[3]
        sun = sun_xyz(self.sun_elevation, self.turbidity)
        self.sun_irradiance = np.maximum(self._rgb @ sun, 0.0) * (LUMINOUS_EFFICACY * UNIT * self.scale)
        d, w = _hemisphere()
        sky = self._sky(d)
        sky_irradiance = (sky * (w * d[:, 1])[:, None]).sum(axis=0)
        self.ground_radiance = self.ground_albedo / np.pi * (self.sun_irradiance * np.sin(e) + sky_irradiance)
        self.ambient = 0.5 * ((sky * w[:, None]).sum(axis=0) / (2.0 * np.pi) + self.ground_radiance)
        if not np.all(np.isfinite(self.sun_irradiance) & np.isfinite(self.ambient)):
            raise ValueError(f"'scale' {self.scale!r} makes the sky's light overflow")

    def _sky(self, directions: np.ndarray) -> np.ndarray:
        xyz = Yxy_to_xyz(sky_Yxy(self.turbidity, self.sun_direction, directions))
        return np.maximum(xyz @ self.xyz_to_rgb().T, 0.0)

    def xyz_to_rgb(self) -> np.ndarray:
        """(3, 3) CIE XYZ in Preetham's kcd/m^2 -> linear Rec.709 in scene units."""
        return self._rgb * (1e3 * UNIT * self.scale)

    def radiance(self, directions) -> np.ndarray:
        """(..., 3) float64 linear Rec.709 radiance (scene units) arriving from unit
        ``directions`` (..., 3): the sky's at or above the horizon, the ground's below
        (what kernels/sky.cl shows behind a frame's volumes: its twin)."""
        d = np.asarray(directions, np.float64)
        return np.where(d[..., 1:2] >= 0.0, self._sky(d), self.ground_radiance)

    def sun_light(self):
        """The sun as the DirectionalLight the renderer sweeps."""
        from .scene import DirectionalLight
        return DirectionalLight(-self.sun_direction, self.sun_irradiance)


class SkyBackground:
    """Owner of kernels/sky.cl: adds the sky behind a rendered frame."""

    def __init__(self, gpu):
        self.gpu = gpu
        self.kernel = gpu.kernel("sky.cl", "add_sky")

    def add(self, rgba: np.ndarray, sky: SkyLight, camera, pixels: np.ndarray | None = None) -> None:
        """In place: rgba ((height, width, 4) float32, premultiplied over black; or (n, 4)
        for (n, 2) continuous pixel coordinates ``pixels``) plus its transmittance times
        the sky's radiance along each pixel's eye ray (through its centre)."""
        import pyopencl as cl
        gpu = self.gpu
        n = rgba.size // 4
        f4 = lambda v: np.array([*v, 0.0], np.float32)
        m = camera.raster()
        coefficients, zenith = perez_terms(sky.turbidity, np.arccos(sky.sun_direction[1]))
        rgb = sky.xyz_to_rgb()
        listed = pixels is not None
        d_pixels = gpu.to_device(np.asarray(pixels, np.float32) if listed else np.zeros(2, np.float32))
        if gpu.host_memory:  # the frame's own memory, no copy
            d_rgba = cl.Buffer(gpu.ctx, cl.mem_flags.READ_WRITE | cl.mem_flags.USE_HOST_PTR, hostbuf=rgba)
        else:
            d_rgba = cl.Buffer(gpu.ctx, cl.mem_flags.READ_WRITE | cl.mem_flags.COPY_HOST_PTR, hostbuf=rgba)
        perez8 = np.zeros((3, 8), np.float32)  # per Y, x, y: A..E, the zenith over F(0, theta_s)
        perez8[:, :5], perez8[:, 5] = coefficients, zenith
        items = -(-n // 8)  # 8 pixels a work-item
        self.kernel(gpu.queue, (round_up(items, 64),), None, d_rgba, np.int32(n), np.int32(camera.width), d_pixels,
                    np.int32(listed), m[1], m[2], m[3], f4(sky.sun_direction), *perez8, f4(rgb[0]), f4(rgb[1]),
                    f4(rgb[2]), f4(sky.ground_radiance))
        gpu.fetch(d_rgba, rgba)
