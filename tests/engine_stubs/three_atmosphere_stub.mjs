// A stand-in for the WebGL entry point of @takram/three-atmosphere (takram-design-engineering/
// three-geospatial, packages/atmosphere/src): AtmosphereParameters records the options it is
// constructed with (as the package's applyOptions copies them), so that running an exported
// module with node shows the values it gives the package.
export class DensityProfileLayer {
  constructor (width, expTerm, expScale, linearTerm, constantTerm) {
    Object.assign(this, { width, expTerm, expScale, linearTerm, constantTerm })
  }
}

export class AtmosphereParameters {
  constructor (options) {
    this.options = options ?? {}
  }

  toUniform () {
    return { value: this.options }
  }
}

export class PrecomputedTexturesGenerator {
  constructor (renderer) {
    this.renderer = renderer
  }

  async update (atmosphere) {
    return { atmosphere }
  }
}
