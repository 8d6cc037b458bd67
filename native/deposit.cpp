#include "deposit.h"

#include <cmath>
#include <stdexcept>
#include <vector>

namespace snowpipe {

namespace {
/// A footprint voxel whose closest surface point turns more than this from the site's normal
/// belongs to another surface: the underside of a thin sheet, or a wall beyond an edge.
const double kSameSurfaceCos = std::cos(60.0 * M_PI / 180.0);
/// A propagation that gains less than this share of what it was offered: the site is full.
constexpr double kFullSiteGain = 0.25;
/// Terrain flatter than this (sine of 2 degrees) has no downhill for a remainder to follow.
constexpr double kLevelSine = 0.0348994967025;
constexpr int kHeightSearchSteps = 8;
/// Beyond this many degrees from theta_AOR a voxel's normal decides stability on its own.
constexpr double kNormalNoiseDeg = 10.0;
constexpr int kNormalSamples = 8;

double degrees_to_radians(double deg) { return deg * M_PI / 180.0; }
} // namespace

// --- Paper 4.1 and 4.5: the closed forms ---------------------------------------------------

void tangent_basis(const openvdb::Vec3d& n, openvdb::Vec3d& u, openvdb::Vec3d& v)
{
    const openvdb::Vec3d helper = std::abs(n[0]) < 0.9 ? openvdb::Vec3d(1, 0, 0) : openvdb::Vec3d(0, 1, 0);
    u = n.cross(helper);
    u.normalize();
    v = n.cross(u);
}

double angle_of_repose(double temperature_c)
{
    if (!(temperature_c >= -35.0 && temperature_c <= 0.0))
        throw std::invalid_argument("temperature must lie in [-35, 0] degrees C (paper 4.1)");
    if (temperature_c <= -8.5) return 50.0 - 30.0 * std::pow(std::abs(temperature_c + 6.0), -0.25);
    return -26.1418 / 8.5 * temperature_c;
}

double shape_volume_coefficient(double alpha)
{
    const double a2 = alpha * alpha;
    return a2 * (1.0 - 0.75 * alpha) + (1.0 + a2 * (2.0 * alpha - 3.0)) / 3.0;
}

double shape_function(double d, double h, double r, double alpha)
{
    if (d < 0.0) d = -d;
    if (d > r) return 0.0;
    if (d <= alpha * r) return -(h / (2.0 * alpha * r * r)) * d * d + h * (1.0 - 0.5 * alpha);
    return -(h / r) * d + h;
}

double stable_height(double theta_deg, double theta_aor_deg, double r)
{
    const double psi = degrees_to_radians(theta_deg - theta_aor_deg);
    if (psi <= 0.0) return 0.0;
    if (psi >= 0.5 * M_PI) return r;
    return std::min(r, r * std::tan(psi));
}

double shape_volume(double h, double r, double alpha)
{
    return M_PI * h * r * r * shape_volume_coefficient(alpha);
}

double surface_angle_deg(const openvdb::Vec3d& n)
{
    return std::asin(openvdb::math::Clamp(n[2], -1.0, 1.0)) * 180.0 / M_PI;
}

// --- Stability and the site ----------------------------------------------------------------

SnowDeposition::SnowDeposition(const DepositSettings& settings) : m_settings(settings)
{
    if (!(settings.package_radius_m > 0.0)) throw std::invalid_argument("package radius must be > 0");
    if (!(settings.deposit_height_m > 0.0)) throw std::invalid_argument("deposit height must be > 0");
    if (!(settings.alpha > 0.0 && settings.alpha <= 1.0)) throw std::invalid_argument("alpha must lie in (0, 1]");
    const double h = std::min(settings.deposit_height_m, settings.package_radius_m);
    m_package_volume = shape_volume(h, settings.package_radius_m, settings.alpha);
}

bool SnowDeposition::is_stable(const openvdb::Vec3d& n) const
{
    return n.lengthSqr() > 0.0 && surface_angle_deg(n) >= m_settings.angle_of_repose_deg;
}

openvdb::Vec3d SnowDeposition::site_normal(const LevelSetSampler& phi_dynamic, const openvdb::Vec3d& x_s) const
{
    const openvdb::Vec3d n0 = phi_dynamic.normal(x_s);
    if (n0.lengthSqr() == 0.0) return n0;
    // A voxel's normal wanders by several degrees where the grid resolves the surface poorly (a
    // thin slab, a staircase of a tilted plane). Close to theta_AOR that decides stability, so
    // there the site's normal is the mean over two rings of the footprint (r/2 and r), CPT'd onto
    // the surface: the slope at the package's scale.
    if (std::abs(surface_angle_deg(n0) - m_settings.angle_of_repose_deg) > kNormalNoiseDeg) return n0;
    openvdb::Vec3d u, v;
    tangent_basis(n0, u, v);
    openvdb::Vec3d sum = n0;
    for (double rho : {0.5 * m_settings.package_radius_m, m_settings.package_radius_m}) {
        for (int k = 0; k < kNormalSamples; ++k) {
            const double t = 2.0 * M_PI * (k + 0.5 * (rho < m_settings.package_radius_m)) / kNormalSamples;
            sum += phi_dynamic.normal(phi_dynamic.closest_point(x_s + rho * (std::cos(t) * u + std::sin(t) * v)));
        }
    }
    const double len = sum.length();
    return len > 1e-12 ? sum / len : n0;
}

DepositSite SnowDeposition::find_site(const LevelSetSampler& phi_dynamic, const openvdb::Vec3d& x_s,
                                      const ReceiveTest& can_receive) const
{
    DepositSite site;
    const openvdb::Vec3d n = site_normal(phi_dynamic, x_s);
    if (!is_stable(n) || (can_receive && !can_receive(x_s))) return site;
    site.stable_height = stable_height(surface_angle_deg(n), m_settings.angle_of_repose_deg,
                                       m_settings.package_radius_m);
    site.accepted = site.stable_height > 0.0;
    site.point = x_s;
    site.normal = n;
    return site;
}

// --- The propagation -----------------------------------------------------------------------

/// The band voxels a deposit at one site may lower, with what each one may take: its value
/// drops by min(h, cap) * shape, shape = F_s(d) / h at its closest point's distance d.
struct SnowDeposition::Footprint {
    struct Cell {
        openvdb::Coord ijk;
        float old_value;
        float shape;
        float cap;  ///< h_AOR of the voxel's own closest surface point
    };
    std::vector<Cell> cells;
    /// Cells whose inside fraction can change: only these count towards the volume gained.
    std::vector<size_t> ramp;
    double inv_dx = 0.0, dx3 = 0.0;
    float band = 0.0f;

    static double inside(double phi, double inv_dx) { return openvdb::math::Clamp(0.5 - phi * inv_dx, 0.0, 1.0); }
    float lowered(const Cell& c, double h) const {
        return std::max(c.old_value - static_cast<float>(std::min<double>(h, c.cap) * c.shape), -band);
    }
    /// The volume (m^3) the grid gains from a deposit of height h, from the voxels' inside
    /// fractions (a linear ramp one voxel wide; exact on average for a unit-gradient field).
    double gained(double h) const {
        double sum = 0.0;
        for (size_t i : ramp) {
            const Cell& c = cells[i];
            sum += inside(lowered(c, h), inv_dx) - inside(c.old_value, inv_dx);
        }
        return sum * dx3;
    }
};

double SnowDeposition::propagate(openvdb::FloatGrid& phi_dynamic, const DepositSite& site, double volume_m3,
                                 const ReceiveTest* can_receive, openvdb::MaskGrid& changed,
                                 openvdb::Vec3d& terrain_normal) const
{
    const double dx = phi_dynamic.voxelSize()[0];
    const double r = m_settings.package_radius_m, alpha = m_settings.alpha;
    const float band = phi_dynamic.background();
    const double h_max = std::min(site.stable_height, r);
    if (!(h_max > 0.0) || !(volume_m3 > 0.0)) return 0.0;

    Footprint fp;
    fp.inv_dx = 1.0 / dx;
    fp.dx3 = dx * dx * dx;
    fp.band = band;
    const openvdb::math::Transform& xform = phi_dynamic.transform();
    const openvdb::Vec3d& c = site.point;
    const openvdb::Vec3d& n_s = site.normal;
    const double lateral = r + 2.0 * dx;           // closest points can sit off the voxel's column
    const double along = band + dx;
    // The bounding box of the cylinder (radius lateral, half height along, axis n_s).
    openvdb::Vec3d reach;
    for (int a = 0; a < 3; ++a)
        reach[a] = lateral * std::sqrt(std::max(0.0, 1.0 - n_s[a] * n_s[a])) + along * std::abs(n_s[a]);
    const openvdb::Coord lo = openvdb::Coord::floor(xform.worldToIndex(c - reach));
    const openvdb::Coord hi = openvdb::Coord::ceil(xform.worldToIndex(c + reach));
    const float near = std::min(band - static_cast<float>(1.5 * dx), static_cast<float>(3.0 * dx));
    const double aor = m_settings.angle_of_repose_deg * M_PI / 180.0;
    const double unstable_below = std::sin(aor);
    const double uncapped_from = std::sin(std::min(0.5 * M_PI, aor + std::atan(h_max / r)));
    auto acc = phi_dynamic.getAccessor();
    openvdb::Vec3d normal_sum(0.0);
    openvdb::Coord ijk;
    for (ijk[0] = lo[0]; ijk[0] <= hi[0]; ++ijk[0]) {
        for (ijk[1] = lo[1]; ijk[1] <= hi[1]; ++ijk[1]) {
            for (ijk[2] = lo[2]; ijk[2] <= hi[2]; ++ijk[2]) {
                const openvdb::Vec3d x = xform.indexToWorld(ijk);
                const openvdb::Vec3d o = x - c;
                const double zn = o.dot(n_s);
                if (std::abs(zn) > along || o.lengthSqr() - zn * zn > lateral * lateral) continue;
                float phi = 0.0f;
                const bool on = acc.probeValue(ijk, phi);
                if (phi <= -band + 1e-6f) continue;  // deep inside: stays at the clamp
                openvdb::Vec3d n = n_s, cp = x - zn * n_s;
                // Near the surface each voxel follows its own closest point; further out, where
                // only collisions and the band's extent read phi, the site's frame will do.
                if (on && std::abs(phi) < near) {
                    const openvdb::Vec3d g(acc.getValue(ijk.offsetBy(1, 0, 0)) - acc.getValue(ijk.offsetBy(-1, 0, 0)),
                                           acc.getValue(ijk.offsetBy(0, 1, 0)) - acc.getValue(ijk.offsetBy(0, -1, 0)),
                                           acc.getValue(ijk.offsetBy(0, 0, 1)) - acc.getValue(ijk.offsetBy(0, 0, -1)));
                    const double len = g.length() / (2.0 * dx);
                    if (len > 0.5) {
                        n = g / (2.0 * dx * len);
                        cp = x - double(phi) * n;
                    }
                } else if (zn <= 0.0 && phi > 0.0) {
                    // Below the site and outside: the far side of a thin sheet, or air under a
                    // ledge. (And the band only needs to grow on the snow's side of the site.)
                    continue;
                }
                if (n.dot(n_s) < kSameSurfaceCos) continue;
                const double d = (cp - c).length();
                if (d >= r) continue;
                if (n[2] <= unstable_below) continue;
                // Only slopes within atan(h / r) of theta_AOR cap the deposit below h (paper 4.5).
                const double cap = n[2] >= uncapped_from
                    ? h_max : stable_height(surface_angle_deg(n), m_settings.angle_of_repose_deg, r);
                if (cap <= 0.0) continue;
                if (can_receive && !(*can_receive)(cp)) continue;
                // Snow settles under gravity: a voxel's surface takes F_s(d) times n.z along its own
                // normal, a rise of F_s(d) straight up (the package's volume still sets h, so a
                // uniform slope is raised as before). In full along its own normal, a steep slope
                // near theta_AOR grew outward into the air with every deposit beside it: a plate's
                // rim grew cornices in some stretches and receded at theta_AOR in the next.
                const float shape = static_cast<float>(shape_function(d, 1.0, r, alpha) * n[2]);
                if (shape <= 0.0f) continue;
                if (std::abs(phi) < dx) normal_sum += n;
                const Footprint::Cell cell{ijk, phi, shape, static_cast<float>(cap)};
                if (phi > -0.5 * dx && fp.lowered(cell, h_max) < 0.5 * dx)
                    fp.ramp.push_back(fp.cells.size());
                fp.cells.push_back(cell);
            }
        }
    }
    if (normal_sum.lengthSqr() > 0.0) terrain_normal = normal_sum.unit();
    if (fp.ramp.empty()) return 0.0;

    // The largest h <= h_max whose gain does not exceed the volume offered, by regula falsi on
    // gained(h), which rises monotonically and almost linearly. Never more than offered: the
    // package's accounting must stay exact.
    double h_lo = 0.0, g_lo = 0.0, h_hi = h_max;
    double h = std::min(h_max, volume_m3 / (M_PI * r * r * shape_volume_coefficient(alpha)));
    for (int step = 0; step < kHeightSearchSteps; ++step) {
        const double g = fp.gained(h);
        if (g <= volume_m3) {
            h_lo = h;
            g_lo = g;
            if (h >= h_max || g >= (1.0 - 1e-3) * volume_m3 || g <= 0.0) break;
            h = std::min(h_hi, h * volume_m3 / g);
        } else {
            h_hi = h;
            h = h_lo + (h_hi - h_lo) * (volume_m3 - g_lo) / (g - g_lo);
        }
        if (!(h > h_lo)) break;
    }
    if (!(g_lo > 0.0)) return 0.0;

    // Renormalization needs to look only where the surface moved: the voxels within a few of it.
    // Further out every voxel moved with the line of voxels it belongs to and stays a distance.
    auto mask = changed.getAccessor();
    const float renormalize_within = static_cast<float>(3.0 * dx);
    for (const auto& cell : fp.cells) {
        const float value = fp.lowered(cell, h_lo);
        if (value < cell.old_value) {
            acc.setValue(cell.ijk, value);
            if (std::abs(value) < renormalize_within) mask.setValueOn(cell.ijk);
        }
    }
    return g_lo;
}

// --- A package's deposit and its remainder -----------------------------------------------------

DepositOutcome SnowDeposition::deposit(openvdb::FloatGrid& phi_dynamic, const DepositSite& site,
                                       double volume_m3, const ReceiveTest* can_receive,
                                       openvdb::MaskGrid& changed) const
{
    DepositOutcome out;
    out.remainder_m3 = volume_m3;
    const double negligible = m_settings.min_remainder_fraction * m_package_volume;
    openvdb::Vec3d terrain = site.normal;
    DepositSite current = site;
    while (current.accepted && out.propagations < m_settings.max_propagations_per_site) {
        const double offered = out.remainder_m3;
        const double gained = propagate(phi_dynamic, current, offered, can_receive, changed, terrain);
        ++out.propagations;
        out.deposited_m3 += gained;
        out.remainder_m3 = volume_m3 - out.deposited_m3;
        if (out.remainder_m3 <= negligible || gained < kFullSiteGain * offered) break;
        // The site rose under its own deposit: look at it again before the next propagation.
        const LevelSetSampler raised(phi_dynamic);
        current = find_site(raised, raised.closest_point(current.point), can_receive ? *can_receive : ReceiveTest());
    }
    out.remainder_m3 = std::max(0.0, out.remainder_m3);
    if (out.remainder_m3 > negligible) {
        // Downhill along the terrain at the package's scale, not along the bumps of earlier deposits.
        openvdb::Vec3d downhill = openvdb::Vec3d(0, 0, -1) + terrain[2] * terrain;
        const double len = downhill.length();
        if (len > kLevelSine) {
            const double r = m_settings.package_radius_m;
            out.remainder_moves = true;
            out.next_position = site.point;
            const double dx = phi_dynamic.voxelSize()[0];
            out.glide_steps = static_cast<uint16_t>(std::min(1000.0, std::ceil(r / dx)));
        }
    }
    return out;
}

} // namespace snowpipe
