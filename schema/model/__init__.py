"""The model of a robot and its object schema: the robot read from a URDF, the schema's
vocabulary (node ids, kinds, roles), the node kinds of levels 0-IV and the builder that
assembles them, random chains. It imports only `zendyn.schema`'s own modules."""
