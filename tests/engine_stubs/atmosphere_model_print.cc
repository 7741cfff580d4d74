// An implementation of the stub atmosphere::Model (atmosphere_model_stub.h) that prints its
// constructor arguments as one JSON object, so that a test can compile and run an exported
// MakeAtmosModel() and read back exactly what Bruneton's Model would be given.
#include <cstdio>
#include <vector>

#include "atmosphere/model.h"

namespace atmosphere {
namespace {

void PrintNumbers(const char* name, const std::vector<double>& values) {
  std::printf("\"%s\": [", name);
  for (size_t i = 0; i < values.size(); ++i) {
    std::printf("%s%.17g", i ? ", " : "", values[i]);
  }
  std::printf("], ");
}

void PrintLayers(const char* name, const std::vector<DensityProfileLayer>& layers) {
  std::printf("\"%s\": [", name);
  for (size_t i = 0; i < layers.size(); ++i) {
    const DensityProfileLayer& l = layers[i];
    std::printf("%s[%.17g, %.17g, %.17g, %.17g, %.17g]", i ? ", " : "", l.width,
                l.exp_term, l.exp_scale, l.linear_term, l.constant_term);
  }
  std::printf("], ");
}

}  // namespace

Model::Model(const std::vector<double>& wavelengths,
             const std::vector<double>& solar_irradiance,
             double sun_angular_radius, double bottom_radius, double top_radius,
             const std::vector<DensityProfileLayer>& rayleigh_density,
             const std::vector<double>& rayleigh_scattering,
             const std::vector<DensityProfileLayer>& mie_density,
             const std::vector<double>& mie_scattering,
             const std::vector<double>& mie_extinction,
             double mie_phase_function_g,
             const std::vector<DensityProfileLayer>& absorption_density,
             const std::vector<double>& absorption_extinction,
             const std::vector<double>& ground_albedo,
             double max_sun_zenith_angle, double length_unit_in_meters,
             unsigned int num_precomputed_wavelengths,
             bool combine_scattering_textures, bool half_precision) {
  std::printf("{");
  PrintNumbers("wavelengths", wavelengths);
  PrintNumbers("solar_irradiance", solar_irradiance);
  std::printf("\"sun_angular_radius\": %.17g, \"bottom_radius\": %.17g, \"top_radius\": %.17g, ",
              sun_angular_radius, bottom_radius, top_radius);
  PrintLayers("rayleigh_density", rayleigh_density);
  PrintNumbers("rayleigh_scattering", rayleigh_scattering);
  PrintLayers("mie_density", mie_density);
  PrintNumbers("mie_scattering", mie_scattering);
  PrintNumbers("mie_extinction", mie_extinction);
  std::printf("\"mie_phase_function_g\": %.17g, ", mie_phase_function_g);
  PrintLayers("absorption_density", absorption_density);
  PrintNumbers("absorption_extinction", absorption_extinction);
  PrintNumbers("ground_albedo", ground_albedo);
  std::printf("\"max_sun_zenith_angle\": %.17g, \"length_unit_in_meters\": %.17g, "
              "\"num_precomputed_wavelengths\": %u, \"combine_scattering_textures\": %s, "
              "\"half_precision\": %s}\n",
              max_sun_zenith_angle, length_unit_in_meters, num_precomputed_wavelengths,
              combine_scattering_textures ? "true" : "false", half_precision ? "true" : "false");
}

Model::~Model() {}
void Model::Init(unsigned int) {}
unsigned int Model::GetShader() const { return 0; }

}  // namespace atmosphere
