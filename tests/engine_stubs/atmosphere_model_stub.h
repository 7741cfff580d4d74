// A stand-in for atmosphere/model.h of ebruneton/precomputed_atmospheric_scattering: the
// declarations an exported Model uses (DensityProfileLayer and the Model constructor, with the
// signature of model.h), so that `g++ -fsyntax-only` checks the generated C++ without OpenGL.
#ifndef ATMOS_TESTS_ATMOSPHERE_MODEL_STUB_H_
#define ATMOS_TESTS_ATMOSPHERE_MODEL_STUB_H_

#include <vector>

namespace atmosphere {

class DensityProfileLayer {
 public:
  DensityProfileLayer() : DensityProfileLayer(0.0, 0.0, 0.0, 0.0, 0.0) {}
  DensityProfileLayer(double width, double exp_term, double exp_scale,
                      double linear_term, double constant_term)
      : width(width), exp_term(exp_term), exp_scale(exp_scale),
        linear_term(linear_term), constant_term(constant_term) {}
  double width;
  double exp_term;
  double exp_scale;
  double linear_term;
  double constant_term;
};

class Model {
 public:
  Model(const std::vector<double>& wavelengths,
        const std::vector<double>& solar_irradiance,
        double sun_angular_radius,
        double bottom_radius,
        double top_radius,
        const std::vector<DensityProfileLayer>& rayleigh_density,
        const std::vector<double>& rayleigh_scattering,
        const std::vector<DensityProfileLayer>& mie_density,
        const std::vector<double>& mie_scattering,
        const std::vector<double>& mie_extinction,
        double mie_phase_function_g,
        const std::vector<DensityProfileLayer>& absorption_density,
        const std::vector<double>& absorption_extinction,
        const std::vector<double>& ground_albedo,
        double max_sun_zenith_angle,
        double length_unit_in_meters,
        unsigned int num_precomputed_wavelengths,
        bool combine_scattering_textures,
        bool half_precision);
  ~Model();
  void Init(unsigned int num_scattering_orders = 4);
  unsigned int GetShader() const;

  static constexpr double kLambdaR = 680.0;
  static constexpr double kLambdaG = 550.0;
  static constexpr double kLambdaB = 440.0;
};

}  // namespace atmosphere

#endif  // ATMOS_TESTS_ATMOSPHERE_MODEL_STUB_H_
