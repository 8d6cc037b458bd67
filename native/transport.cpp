#include "transport.h"

#include <cmath>

namespace snowpipe {

namespace {
constexpr double kOverhangZ = -0.02;  // n.z below this: the surface faces down (paper 4.2)
/// A slide package leaves a surface steeper than this (normal within 10 degrees of horizontal):
/// it falls from there as a flake rather than creeping down a wall.
const double kDetachSine = std::sin(10.0 * M_PI / 180.0);
/// Where one step turns the normal by more than this, the package has slid over an edge.
const double kEdgeCos = std::cos(45.0 * M_PI / 180.0);
// The R2 sequence (Roberts 2018): 1/g and 1/g^2 for the plastic number g.
constexpr double kR2a = 0.7548776662466927;
constexpr double kR2b = 0.5698402909980532;

bool outside(const openvdb::Vec3d& x, const TraceSettings& s)
{
    return x[0] < s.domain_lo[0] || x[1] < s.domain_lo[1] || x[2] < s.domain_lo[2] ||
           x[0] > s.domain_hi[0] || x[1] > s.domain_hi[1] || x[2] > s.domain_hi[2];
}

void fall_from(SnowPackage& package, const openvdb::Vec3d& from, const openvdb::Vec3d& n, double offset)
{
    package.flake.position = from + n * offset;
    package.kind = PackageKind::wind_package;
    package.flake.velocity = openvdb::Vec3d(0.0);
}

double fraction(double x) { return x - std::floor(x); }

/// Where a colliding wind package lands: the first point of the surface along its path, found
/// by sphere tracing along its velocity (straight down from rest) for at most @a reach metres.
/// The paper centres it at its closest point instead (4.3, Fig. 6), which gathers the snow
/// passing within r_wp of a convex surface onto it and starves hollows, (1 + r_wp/R)^2 times on
/// a ball of radius R: bumps then feed themselves and the snow grows rough. Landing on the path
/// keeps the snow a surface receives to what falls onto it. Returns false for a path that only
/// grazes the surface; @a x then stays where it is.
bool land_on_path(openvdb::Vec3d& x, const openvdb::Vec3d& velocity, const LevelSetSampler& phi, double reach)
{
    const double dx = phi.voxel_size();
    const double speed = velocity.length();
    const openvdb::Vec3d dir = speed > 1e-9 ? velocity / speed : openvdb::Vec3d(0, 0, -1);
    openvdb::Vec3d y = x;
    double travelled = 0.0;
    for (int k = 0; k < 256; ++k) {
        const double p = phi.value(y);
        if (p <= 0.1 * dx) {
            x = y;
            return true;
        }
        const double step = std::max(p, 0.25 * dx);
        if (travelled + step > reach) return false;
        y += step * dir;
        travelled += step;
    }
    return false;
}

} // namespace

uint64_t splitmix64(uint64_t& state)
{
    uint64_t z = (state += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}

double uniform01(uint64_t& state) { return (splitmix64(state) >> 11) * 0x1.0p-53; }

std::vector<SnowPackage> emit_wind_packages(const EmissionPatch& patch, uint64_t first_id,
                                            size_t count, double volume_m3, uint64_t seed,
                                            const WindField& wind, double fall_speed_mps)
{
    uint64_t shot_state = seed * 0xD1B54A32D192ED03ULL;
    const double offset_u = uniform01(shot_state), offset_v = uniform01(shot_state);
    std::vector<SnowPackage> packages(count);
    for (size_t i = 0; i < count; ++i) {
        SnowPackage& p = packages[i];
        p.id = first_id + i;
        p.kind = PackageKind::wind_package;
        p.volume_m3 = volume_m3;
        // n * a mod 1 in two steps keeps full precision for ids far beyond 2^32.
        const double n = static_cast<double>(p.id + 1);
        const double u = fraction(offset_u + fraction(n * kR2a));
        const double v = fraction(offset_v + fraction(n * kR2b));
        p.flake.position = openvdb::Vec3d(patch.lo[0] + u * (patch.hi[0] - patch.lo[0]),
                                          patch.lo[1] + v * (patch.hi[1] - patch.lo[1]), patch.z);
        p.flake.velocity = wind.velocity(p.flake.position) - openvdb::Vec3d(0.0, 0.0, fall_speed_mps);
        uint64_t state = seed * 0xD1B54A32D192ED03ULL ^ (p.id + 1) * 0x9E3779B97F4A7C15ULL;
        splitmix64(state);
        p.flake.flutter_phase = 2.0 * M_PI * uniform01(state);
        p.flake.flutter_frequency = 0.5 + uniform01(state);
        p.rng_state = state;
    }
    return packages;
}

TraceResult trace_package(SnowPackage& package, const LevelSetSampler& phi_dynamic,
                          const WindField& wind, const ReceiveTest& can_receive,
                          const TraceSettings& settings)
{
    const double dx = phi_dynamic.voxel_size();
    const double r = settings.package_radius_m;
    openvdb::Vec3d& x = package.flake.position;
    TraceResult result;
    for (uint32_t local = 0; local < settings.steps_per_trace; ++local, ++package.steps) {
        if (package.steps >= settings.max_steps) return {TraceOutcome::stuck, {}};
        if (outside(x, settings)) return {TraceOutcome::lost, {}};
        if (package.kind == PackageKind::wind_package) {
            const double phi = phi_dynamic.value(x);
            double free_distance = std::max(phi - r, 0.5 * dx);
            if (phi <= r) {  // collision (paper 4.3); inside counts too, it tunnelled
                if (land_on_path(x, package.flake.velocity, phi_dynamic, 2.0 * r + dx)) {
                    x = phi_dynamic.closest_point(x);
                    package.kind = PackageKind::slide_package;
                    continue;
                }
                free_distance = std::max(phi, 0.25 * dx);  // a grazing pass: it falls on
            }
            // phi is a lower bound of the free distance (clamped to the band), so this step
            // can never jump over a surface.
            const double dt = flake_max_dt(settings.flake, wind, free_distance);
            flake_step(package.flake, wind, settings.flake, dt);
            continue;
        }
        const openvdb::Vec3d before = x;
        x = phi_dynamic.closest_point(x);
        const openvdb::Vec3d n = phi_dynamic.normal(x);
        if (n.lengthSqr() == 0.0 || std::abs(phi_dynamic.value(x)) > 0.5 * r + dx) {
            fall_from(package, before, openvdb::Vec3d(0.0), 0.0);
            continue;
        }
        if (n[2] < kOverhangZ) {
            fall_from(package, x, n, r + dx);
            continue;
        }
        if (package.glide_steps > 0) {
            --package.glide_steps;
        } else {
            const DepositSite site = settings.deposition->find_site(phi_dynamic, x, can_receive);
            if (site.accepted) {
                ++package.steps;
                return {TraceOutcome::stable, site};
            }
        }
        if (n[2] < kDetachSine) {  // a wall: the package falls past it instead of creeping down
            fall_from(package, x, n, r + dx);
            continue;
        }
        openvdb::Vec3d tangent = openvdb::Vec3d(0, 0, -1) + n[2] * n;
        if (tangent.length() < 1e-3) return {TraceOutcome::lost, {}};  // level, and it may not stay
        tangent.normalize();
        const openvdb::Vec3d next = phi_dynamic.closest_point(x + dx * tangent);
        const openvdb::Vec3d n_next = phi_dynamic.normal(next);
        if (n_next.dot(n) < kEdgeCos || n_next[2] < kDetachSine) {
            fall_from(package, x, n, r + dx);
            continue;
        }
        x = next;
    }
    return {TraceOutcome::in_flight, {}};
}

} // namespace snowpipe
