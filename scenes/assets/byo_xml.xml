<!-- Bring your own scene, Mitsuba 3 XML: a small street at night (scenes/byo_xml.toml).
     World axes as the recipes: x forward, y left, z up, metres. Ids carry the rules of the
     recipe: glare_* / ambient_* emitters, car_* / person_* / sign_* labelled objects. -->
<scene version="3.0.0">
  <default name="lamp" value="20000"/>
  <bsdf type="diffuse" id="asphalt"><rgb name="reflectance" value="0.12, 0.12, 0.12"/></bsdf>
  <bsdf type="diffuse" id="plaster"><rgb name="reflectance" value="0.6, 0.55, 0.5"/></bsdf>

  <shape type="rectangle" id="road">
    <transform name="to_world"><scale x="65" y="5"/><translate x="55"/></transform>
    <ref id="asphalt"/>
  </shape>
  <shape type="rectangle" id="wall_left">
    <transform name="to_world"><scale x="65" y="3"/><rotate x="1" angle="90"/>
      <translate x="55" y="9" z="3"/></transform>
    <ref id="plaster"/>
  </shape>
  <shape type="rectangle" id="wall_right">
    <transform name="to_world"><scale x="65" y="3"/><rotate x="1" angle="-90"/>
      <translate x="55" y="-9" z="3"/></transform>
    <ref id="plaster"/>
  </shape>

  <!-- a parked car (two cubes: one instance car_01) and an oncoming car with its low beam -->
  <shape type="cube" id="car_01_body">
    <transform name="to_world"><scale x="2.25" y="0.9" z="0.7"/><translate x="25" y="1.75" z="0.7"/></transform>
    <bsdf type="twosided"><bsdf type="roughplastic">
      <rgb name="diffuse_reflectance" value="0.7, 0.1, 0.1"/><float name="alpha" value="0.2"/>
    </bsdf></bsdf>
  </shape>
  <shape type="cube" id="car_01_roof">
    <transform name="to_world"><scale x="1.1" y="0.8" z="0.05"/><translate x="25" y="1.75" z="1.45"/></transform>
    <bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.2, 0.2"/></bsdf>
  </shape>
  <shape type="cube" id="car_02_body">
    <transform name="to_world"><scale x="2.25" y="0.9" z="0.7"/><translate x="45" y="-1.75" z="0.7"/></transform>
    <bsdf type="diffuse"><rgb name="reflectance" value="0.5, 0.5, 0.55"/></bsdf>
  </shape>
  <emitter type="spot" id="glare_beam_02">
    <transform name="to_world"><lookat origin="42.7, -1.75, 0.7" target="0, -1.2, 0.0"/></transform>
    <rgb name="intensity" value="20000"/>
    <float name="cutoff_angle" value="25"/>
  </emitter>

  <!-- a pedestrian (cylinder body, sphere head: one instance person_01) and a round sign -->
  <shape type="cylinder" id="person_01_body">
    <point name="p0" x="18" y="5.5" z="0"/><point name="p1" x="18" y="5.5" z="1.5"/>
    <float name="radius" value="0.22"/>
    <bsdf type="diffuse"><rgb name="reflectance" value="0.3, 0.3, 0.6"/></bsdf>
  </shape>
  <shape type="sphere" id="person_01_head">
    <point name="center" x="18" y="5.5" z="1.65"/><float name="radius" value="0.14"/>
    <bsdf type="diffuse"><rgb name="reflectance" value="0.5, 0.4, 0.35"/></bsdf>
  </shape>
  <shape type="disk" id="sign_01">
    <transform name="to_world"><scale value="0.5"/><rotate y="1" angle="-90"/>
      <translate x="30" y="-6.5" z="2.5"/></transform>
    <bsdf type="diffuse"><rgb name="reflectance" value="0.8, 0.8, 0.8"/></bsdf>
  </shape>

  <!-- luminaires over the road (facing down: a rectangle's front side is +z, flipped) -->
  <shape type="rectangle" id="glare_lamp_01">
    <transform name="to_world"><scale x="0.5" y="1"/><rotate x="1" angle="180"/>
      <translate x="20.5" z="6"/></transform>
    <emitter type="area"><rgb name="radiance" value="$lamp"/></emitter>
  </shape>
  <shape type="sphere" id="glare_lamp_02">
    <point name="center" x="50.5" y="0" z="6"/><float name="radius" value="0.5"/>
    <emitter type="area"><rgb name="radiance" value="$lamp"/></emitter>
  </shape>
  <!-- a shop light (point) and the night sky glow, both ambient -->
  <emitter type="point" id="ambient_shop_light">
    <point name="position" x="29" y="8" z="3"/><rgb name="intensity" value="300"/>
  </emitter>
  <emitter type="constant" id="ambient_sky"><rgb name="radiance" value="0.02"/></emitter>
</scene>
