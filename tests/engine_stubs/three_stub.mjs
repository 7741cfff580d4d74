// A stand-in for the two three.js classes an exported @takram/three-atmosphere module uses.
export class Vector3 {
  constructor (x = 0, y = 0, z = 0) {
    Object.assign(this, { x, y, z })
  }
}

export class Color {
  constructor (r = 1, g = r, b = r) {
    Object.assign(this, { r, g, b })
  }
}
