asyncapi: 3.0.0
info:
  title: rfidloc wire contract
  version: 1.0.0
  description: |
    Zenoh key expressions and JSON payloads of rfidloc (v1). Reference text:
    docs/wire-contract.md; implementation: service/rfidloc/wire.py.
    Payloads are UTF-8 JSON (encoding application/json); v1 consumers ignore unknown fields.
defaultContentType: application/json
servers:
  embedded:
    host: 127.0.0.1:7447
    protocol: zenoh
    description: The service's own Zenoh peer (multicast scouting off).
channels:
  reads:
    address: rfid/v1/{site}/reads/{reader_id}
    parameters:
      site: {description: site name (one key chunk)}
      reader_id: {description: reader id (one key chunk)}
    messages:
      readRound: {$ref: '#/components/messages/readRound'}
      readBatch: {$ref: '#/components/messages/readBatch'}
  odom:
    address: rfid/v1/{site}/odom/{robot_id}
    parameters:
      site: {description: site name}
      robot_id: {description: robot id}
    messages:
      odometry: {$ref: '#/components/messages/odometry'}
  truth:
    address: rfid/v1/{site}/truth/{entity_id}
    parameters:
      site: {description: site name}
      entity_id: {description: robot, object, or robot/tags/EPC}
    messages:
      truth: {$ref: '#/components/messages/truth'}
  poses:
    address: rfid/v1/{site}/poses/{entity_id}
    description: Robots and objects (world frame); also answered by the queryable on poses/**.
    parameters:
      site: {description: site name}
      entity_id: {description: robot or object id}
    messages:
      pose: {$ref: '#/components/messages/pose'}
  tagPoses:
    address: rfid/v1/{site}/poses/{robot_id}/tags/{epc}
    parameters:
      site: {description: site name}
      robot_id: {description: robot id}
      epc: {description: EPC, upper-case hex}
    messages:
      pose: {$ref: '#/components/messages/pose'}
  events:
    address: rfid/v1/{site}/events/{zone}/{entity}
    description: Zone and entity events (docs/zones.md); {zone} is _ for events of no zone
      (appeared, lost, moved).
    parameters:
      site: {description: site name}
      zone: {description: "zone id, or _"}
      entity: {description: robot or object id, or a tag's EPC}
    messages:
      event: {$ref: '#/components/messages/event'}
  serviceAlive:
    address: rfid/v1/{site}/alive/service/{instance}
    description: Liveliness token of a service instance serving the site.
    parameters:
      site: {description: site name}
      instance: {description: service instance id}
  serviceSessionAlive:
    address: rfid/v1/{site}/alive/service/{instance}/{zid}
    description: Liveliness token naming the Zenoh session (zid) of a service instance serving
      the site; a pose query's replies are taken only from such sessions.
    parameters:
      site: {description: site name}
      instance: {description: service instance id}
      zid: {description: the instance's Zenoh session id (hex)}
  readerAlive:
    address: rfid/v1/{site}/alive/reader/{reader_id}
    description: Liveliness token declared by emulators and reader bridges.
    parameters:
      site: {description: site name}
      reader_id: {description: reader id}
operations:
  receiveReads:
    action: receive
    channel: {$ref: '#/channels/reads'}
  receiveOdometry:
    action: receive
    channel: {$ref: '#/channels/odom'}
  sendPoses:
    action: send
    channel: {$ref: '#/channels/poses'}
  sendTagPoses:
    action: send
    channel: {$ref: '#/channels/tagPoses'}
  sendEvents:
    action: send
    channel: {$ref: '#/channels/events'}
components:
  messages:
    readRound:
      payload: {$ref: '#/components/schemas/ReadRound'}
    readBatch:
      summary: A batch of rounds of one reader; for a robot's UHF reader, exactly one sweep.
      payload:
        type: array
        minItems: 1
        items: {$ref: '#/components/schemas/ReadRound'}
    odometry:
      payload: {$ref: '#/components/schemas/Odometry'}
    truth:
      payload: {$ref: '#/components/schemas/Truth'}
    pose:
      payload: {$ref: '#/components/schemas/Pose'}
    event:
      payload: {$ref: '#/components/schemas/Event'}
  schemas:
    Id:
      type: string
      pattern: '^[A-Za-z0-9_.:-]{1,128}$'
    TagRead:
      type: object
      required: [epc]
      properties:
        epc: {type: string, pattern: '^[0-9A-Fa-f]{4,64}$', description: LLRP EPC}
        rssi_dbm: {type: [number, 'null'], description: LLRP PeakRSSI}
        phase_rad: {type: [number, 'null'], description: LLRP RFPhaseAngle in radians}
        channel_mhz: {type: [number, 'null'], description: carrier frequency}
        count: {type: integer, minimum: 1, default: 1, description: LLRP TagSeenCount}
    ReadRound:
      type: object
      required: [reader_id, seq, t, antenna]
      properties:
        v: {const: 1}
        reader_id: {$ref: '#/components/schemas/Id'}
        seq: {type: integer, minimum: 0, description: per reader, strictly increasing}
        t: {type: number, description: unix seconds}
        antenna: {type: integer, minimum: 1, description: LLRP AntennaID}
        tx_power_dbm: {type: [number, 'null']}
        reads:
          type: array
          items: {$ref: '#/components/schemas/TagRead'}
        clock_offset_s:
          type: [number, 'null']
          description: >-
            replays only: the sender's replay clock minus its wall clock when published (s);
            a site with clock 'replay' judges freshness against it, other sites ignore it
    Odometry:
      type: object
      required: [robot_id, seq, t, dx, dy, dtheta]
      properties:
        v: {const: 1}
        robot_id: {$ref: '#/components/schemas/Id'}
        seq: {type: integer, minimum: 0}
        t: {type: number}
        dx: {type: number, description: metres, robot frame at the previous pose}
        dy: {type: number}
        dtheta: {type: number, description: radians}
        clock_offset_s:
          type: [number, 'null']
          description: replays only, as in ReadRound
    Truth:
      type: object
      required: [entity_id, kind, t, x, y]
      properties:
        v: {const: 1}
        entity_id: {type: string}
        kind: {enum: [robot, object, tag]}
        t: {type: number}
        x: {type: number}
        y: {type: number}
        theta: {type: [number, 'null']}
    Pose:
      type: object
      required: [site, entity_id, kind, frame, t, t_update, x, y, theta, cov, estimator, variant, status]
      properties:
        v: {const: 1}
        site: {$ref: '#/components/schemas/Id'}
        entity_id: {type: string}
        kind: {enum: [robot, object, tag]}
        frame: {type: string, description: "'world' or 'robot/{robot_id}'"}
        t: {type: [number, 'null'], description: newest observation used}
        t_update: {type: number, description: wall clock when computed}
        x: {type: number}
        y: {type: number}
        theta: {type: [number, 'null']}
        cov:
          type: array
          minItems: 3
          maxItems: 3
          items: {type: array, minItems: 3, maxItems: 3, items: {type: number}}
        range_m: {type: [number, 'null']}
        bearing_rad: {type: [number, 'null']}
        estimator: {enum: [hf_mcl, uhf_tag_pf, map_match]}
        variant: {type: string}
        status: {enum: [initialising, converged, ambiguous, lost]}
        quality: {type: object, additionalProperties: {type: number}}
        source_seq: {type: [integer, 'null']}
    Event:
      type: object
      required: [id, site, type, t, entity, kind, zone, probability, pose]
      properties:
        v: {const: 1}
        id: {type: string, description: unique id of the event}
        site: {$ref: '#/components/schemas/Id'}
        type: {enum: [entered, exited, dwell, moved, appeared, lost]}
        t: {type: number, description: t_update of the pose that caused it}
        entity: {type: string, description: robot or object id, or a tag's EPC}
        kind: {enum: [robot, object, tag]}
        zone: {type: [string, 'null'], description: entered, exited, dwell; else null}
        zone_kind: {enum: [area, dock_door, shelf, null]}
        probability:
          type: [number, 'null']
          description: "entered, exited, dwell: probability that the entity is inside the zone;
            moved: chi-square(2) probability of the displacement; appeared, lost: null"
        duration_s: {type: [number, 'null'], description: "dwell, exited: time inside"}
        distance_m: {type: [number, 'null'], description: "moved: how far its mean moved"}
        pose: {$ref: '#/components/schemas/Pose'}
