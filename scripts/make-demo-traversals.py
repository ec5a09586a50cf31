#!/usr/bin/env python3
"""Writes the demo traversals docs/examples/demo-summer.jsonl and demo-winter.jsonl.

Ashford is an invented small-town district (four streets: Main Street, Church Street, Mill
Road, Elm Street; 44 places 18-28 m apart). Every place below is written by hand, twice:

  S:  static objects seen in summer, left to right     TS: transient clutter in summer
  PS: an operator-like prose description (summer)      XS: an optional extra summer frame
  W:  the same place in winter, other wording/order, some objects missing or covered
  TW: transient clutter in winter                      PW: winter prose   XW: extra winter frame

Transient things (vehicles, people, animals) are there on purpose: the graph pipeline drops
them, so they must never decide a match. This script only lays the hand-written items out as
VLM-style enumerations ("From left to right, the features are: 1. ...; 2. ...") plus the
prose, and places the points on the map (summer exact, winter jittered by 1.5-4 m).
Deterministic: running it again rewrites byte-identical files.

    python3 scripts/make-demo-traversals.py            # writes docs/examples/demo-*.jsonl
"""

import json
import math
import random
from pathlib import Path

# Origin of the local metric grid (the corner of Main Street and Mill Road). x east, y north.
ORIGIN_LAT, ORIGIN_LON = 43.62150, -72.88400
M_PER_DEG_LAT = 111_320.0
M_PER_DEG_LON = 111_320.0 * math.cos(math.radians(ORIGIN_LAT))

PLACES = r"""
# --- Main Street, south to north (x = 0) ---------------------------------------------------
== main-01 @ 0 0
S: a green street sign reading "MILL RD"
S: a red brick hardware store with a sign reading "ASHFORD HARDWARE"
S: wheelbarrows and garden tools displayed on the sidewalk
S: a tall maple tree with dense green foliage
S: a black iron street lamp with a hanging flower basket
S: a low stone wall along the brook
TS: a pickup truck parked at the curb
TS: two pedestrians crossing the street
PS: A red brick hardware store with a sign reading "ASHFORD HARDWARE" stands at the corner, next to a green street sign reading "MILL RD". A tall maple tree is in front of the store and a low stone wall runs along the brook.
W: a street sign for "MILL RD" on a metal post
W: a bare maple tree
W: a red brick store with the sign "ASHFORD HARDWARE" above a row of snow shovels
W: a black street lamp
W: a stone wall capped with snow
TW: a snowplow passing by
TW: a man in a red parka
PW: The hardware store on the corner is red brick with "ASHFORD HARDWARE" painted over the door, next to a leafless maple tree. Across from it is the "MILL RD" street sign.

== main-02 @ 0 22
S: a two-story white clapboard building with a sign reading "KELLER'S BAKERY"
S: a red and white striped awning over the front window
S: two small cafe tables on the sidewalk
S: a wooden bench with a brass plaque
S: a young linden tree in a metal tree guard
S: a blue mailbox
TS: a woman pushing a stroller
TS: a silver sedan parked in front
PS: A white clapboard bakery with a red and white striped awning and a sign reading "KELLER'S BAKERY". A blue mailbox is next to a wooden bench in front of the bakery.
XS: Two cafe tables sit under the striped awning of the bakery, beside a young linden tree in a metal guard.
W: a blue mailbox
W: a white wooden bakery with the sign "KELLER'S BAKERY"
W: a rolled-up awning above the window
W: a leafless linden tree inside a metal guard
W: a wooden bench covered with snow
TW: a delivery van double-parked
TW: a line of people at the door
PW: "KELLER'S BAKERY" is in a white clapboard building with its awning rolled up for the winter; a blue mailbox stands next to the door and a snowy bench is beside a bare linden tree.

== main-03 @ 0 48
S: a narrow brick building with a green sign reading "THE COPPER KETTLE"
S: a chalkboard menu stand on the sidewalk
S: a large front window with gold lettering
S: a planter box with red geraniums
S: a fire hydrant painted yellow
S: a black iron street lamp
TS: a man walking a dog
TS: a motorcycle parked at the curb
PS: A narrow brick restaurant with a green sign reading "THE COPPER KETTLE" has a chalkboard menu stand in front of it. A yellow fire hydrant is next to a planter box of red geraniums.
W: a black street lamp with a pine wreath
W: a yellow fire hydrant half buried in a snowbank
W: an empty planter box
W: a narrow brick restaurant with a green sign over the door
W: a front window with gold lettering
TW: a parked SUV
TW: two pedestrians with shopping bags
PW: A narrow brick restaurant with a green sign over the door, behind a yellow fire hydrant in a snowbank and an empty planter box.

== main-04 @ 0 70
S: a gray stone bank building with tall columns
S: carved lettering reading "FARMERS SAVINGS BANK" above the entrance
S: a bronze clock on a tall post
S: an ATM set into the wall
S: a row of trimmed boxwood hedges
S: a bike rack
TS: a red car stopped at the traffic light
TS: a person using the ATM
PS: A gray stone bank with tall columns and the words "FARMERS SAVINGS BANK" carved above the entrance. A bronze clock on a post stands in front of the bank, next to a bike rack.
W: an empty bike rack
W: a granite bank with four columns and the name "FARMERS SAVINGS BANK"
W: a bronze post clock
W: shrubs wrapped in burlap
W: an ATM beside the door
TW: a black pickup truck
TW: a worker shoveling the steps
PW: Across the street is the columned stone bank, "FARMERS SAVINGS BANK", with the bronze clock on its post in front of it.

== main-05 @ 0 88
S: a white building with a green cross sign and the name "ASHFORD PHARMACY"
S: a glass bus shelter with a route map
S: a bench inside the bus shelter
S: a trash can
S: a white fence around a small parking lot
S: a flowering crabapple tree
TS: a city bus pulling away
TS: a teenager on a bicycle
PS: A bus shelter with a route map is in front of the "ASHFORD PHARMACY", which has a green cross sign. A crabapple tree stands next to the white fence of a small parking lot.
XS: From left to right, the main features include: 1. A glass bus shelter. 2. A green illuminated cross. 3. A pharmacy window with a poster reading "SUNSCREEN SALE".
W: a pharmacy with a lit green cross and the sign "ASHFORD PHARMACY"
W: a poster reading "FLU SHOTS TODAY" in the window
W: a bus shelter with snow on its roof
W: a trash can
W: a bare crabapple tree by a white fence
TW: a school bus
TW: a woman waiting in the shelter
PW: A bus stop shelter stands in front of a white pharmacy with a green cross; the sign says "ASHFORD PHARMACY".

== main-06 @ 0 112
S: a brick post office with the words "UNITED STATES POST OFFICE" above the door
S: a flagpole with an American flag
S: two blue collection mailboxes
S: a granite stairway with a metal handrail
S: a tall elm tree
TS: a mail truck at the curb
TS: a man carrying a parcel
PS: A brick post office with "UNITED STATES POST OFFICE" above the door and a flagpole in front of it. Two blue mailboxes are next to the stairway.
W: a flagpole
W: a brick post office with "UNITED STATES POST OFFICE" over the entrance
W: a granite stairway with a handrail
W: a pair of blue mailboxes
W: a leafless elm tree
TW: a white van
TW: a person with a dog
PW: The flag is flying in front of the brick post office; two blue mailboxes are beside the salted steps.

== main-07 @ 0 140
S: a small bookshop with a bay window and a hanging sign reading "PAGE & QUILL"
S: a large mural of a hot-air balloon over green hills on the side wall
S: a cart of used books on the sidewalk
S: a narrow alley
S: a wooden bench
S: a street lamp
TS: a woman browsing the book cart
TS: a parked blue hatchback
PS: A bookshop with a bay window and a hanging sign reading "PAGE & QUILL". On its side wall is a large mural of a hot-air balloon over green hills.
XS: A cart of used books stands on the sidewalk in front of the bay window, next to a wooden bench.
W: a street lamp
W: a bookshop with a hanging sign "PAGE & QUILL" and a bay window
W: a mural of a hot air balloon on a brick wall
W: a narrow alley
TW: a pickup truck
TW: two children in snowsuits
PW: The mural of a hot-air balloon is on the side of the "PAGE & QUILL" bookshop, next to a narrow alley.
XW: A narrow alley runs between the bookshop and the next building, with a street lamp at the corner.

== main-08 @ 0 160
S: a two-story stone library with arched windows
S: engraved lettering reading "ASHFORD FREE LIBRARY"
S: a book drop box
S: a stone lion statue beside the steps
S: a lawn with flower beds
S: a bike rack
TS: a cyclist locking a bike
TS: a family walking on the sidewalk
PS: A stone library with arched windows and "ASHFORD FREE LIBRARY" engraved over the entrance. A stone lion statue sits beside the steps, next to a book drop box.
W: a book drop box
W: a stone lion statue wearing a knitted scarf
W: a stone library with arched windows, "ASHFORD FREE LIBRARY"
W: a snow-covered lawn
TW: a parked minivan
TW: a man pulling a sled
PW: A stone library with arched windows has the name "ASHFORD FREE LIBRARY" over the door; beside the steps is a stone lion statue.

== main-09 @ 0 185
S: a round stone fountain with a bronze heron statue
S: a green street sign reading "CHURCH ST"
S: two park benches facing the fountain
S: a large oak tree on the town green
S: a crosswalk with white stripes
S: a flower bed with marigolds
TS: children playing by the fountain
TS: a white van parked along the green
PS: A round stone fountain with a bronze heron statue on the town green, next to a large oak tree. Two park benches face the fountain and a green street sign reads "CHURCH ST".
XS: From left to right, the four main features are: 1) A crosswalk with white stripes, 2) A green street sign reading "CHURCH ST", 3) A bed of orange marigolds, 4) A bronze heron on a stone fountain.
W: a fountain covered with a wooden box
W: a bronze heron statue on top of the cover
W: a street sign reading "CHURCH ST"
W: a bare oak tree
W: a crosswalk
TW: a snow-covered car
TW: people walking with shopping bags
PW: The fountain on the green is covered with planks for the winter, with only the bronze heron showing above the wooden cover; a leafless oak tree is behind it.

== main-10 @ 0 210
S: a white church with a tall steeple and a clock
S: a sign board reading "FIRST CONGREGATIONAL CHURCH"
S: a black wrought-iron fence
S: red double doors at the top of the steps
S: a large sugar maple tree on the lawn
S: a small cemetery with slate headstones
TS: a wedding party on the steps
TS: cars parked along the fence
PS: A white church with a tall steeple and a clock behind a black wrought-iron fence. A sign board in front reads "FIRST CONGREGATIONAL CHURCH". A sugar maple tree is next to the church.
XS: Behind the church is a small cemetery with slate headstones.
W: a wrought-iron fence with a wreath
W: a sign board buried in a snowbank
W: a white church steeple with a clock
W: red double doors
W: slate headstones in the snow
TW: a plow truck
TW: a man in a black coat
PW: A white steepled church with a clock face and red doors, behind an iron fence hung with a wreath.

== main-11 @ 0 232
S: a barber shop with a red, white and blue barber pole
S: a window sign reading "NICK'S BARBER SHOP"
S: a laundromat with a sign reading "SUDS LAUNDROMAT"
S: a bench in front of the laundromat
S: a parking meter
S: a utility pole with power lines
TS: a man waiting on the bench
TS: a gray sedan at the parking meter
PS: A barber shop with a striped barber pole and the sign "NICK'S BARBER SHOP", next to the "SUDS LAUNDROMAT". A bench is in front of the laundromat.
W: a utility pole with power lines
W: a laundromat called "SUDS LAUNDROMAT" with steamed-up windows
W: a barber pole
W: a sign reading "NICK'S BARBER SHOP"
W: a parking meter with a cap of snow
TW: a taxi
TW: a woman carrying a laundry basket
PW: "NICK'S BARBER SHOP" with its spinning barber pole is to the left of the "SUDS LAUNDROMAT".

== main-12 @ 0 250
S: a gas station with a green canopy
S: a tall price sign reading "MAPLE FUEL"
S: four fuel pumps under the canopy
S: a small convenience store
S: a propane tank cage
S: an air pump
TS: a car refueling at the pump
TS: a motorcycle
PS: A gas station with a green canopy over four fuel pumps and a tall sign reading "MAPLE FUEL". A small convenience store is behind the pumps, next to a propane tank cage.
XS: From left to right, the features are: 1. An air pump; 2. A propane tank cage; 3. An ice freezer by the store entrance.
W: a tall sign reading "MAPLE FUEL" with prices
W: a green canopy
W: fuel pumps
W: a convenience store with a window sign "HOT COFFEE"
W: a pile of windshield washer fluid jugs
TW: a pickup truck with a plow blade
TW: a man pumping gas
PW: The "MAPLE FUEL" gas station: a green canopy over the pumps and a convenience store behind them.
XW: An air pump and a propane tank cage stand at the side of the convenience store.

== main-13 @ 0 276
S: a pizza restaurant with a red awning
S: a neon sign reading "TONY'S PIZZA"
S: a window decal reading "OPEN LATE"
S: a green trash can
S: a young tree in a brick planter
S: a black iron railing
TS: a delivery scooter
TS: two teenagers eating pizza
PS: A pizza restaurant with a red awning and a neon sign reading "TONY'S PIZZA". A green trash can is next to a young tree in a brick planter.
W: a neon "TONY'S PIZZA" sign
W: a red awning heavy with snow
W: a green trash can
W: a bare young tree in a brick planter
TW: a delivery car
TW: a person shoveling the sidewalk
PW: A pizza place with a red awning, "TONY'S PIZZA" in neon letters in the window.

== main-14 @ 0 300
S: a red brick fire station with three large garage doors
S: a sign reading "ASHFORD FIRE DEPT"
S: a brick hose-drying tower
S: a flagpole
S: an antique fire bell on a granite base
S: a paved apron in front of the doors
TS: a fire truck parked on the apron
TS: a firefighter washing the truck
PS: A red brick fire station with three garage doors and a sign reading "ASHFORD FIRE DEPT". A brick tower rises next to the station, and an antique fire bell sits on a granite base.
W: an antique bell on a granite base
W: a brick fire station with three red garage doors
W: lettering reading "ASHFORD FIRE DEPT"
W: a square brick tower
W: a flagpole
TW: a red fire truck
TW: a man with a snowblower
PW: The brick fire station, "ASHFORD FIRE DEPT", with its three red doors, a square tower and an old bell in front.

== main-15 @ 0 322
S: a small white ice cream stand with a sign reading "THE DAIRY BAR"
S: a large plastic ice cream cone on the roof
S: a menu board listing flavors
S: three picnic tables on the grass
S: a row of young maple trees
S: a wooden fence
TS: a line of people at the window
TS: parked cars
PS: A small white ice cream stand with a giant ice cream cone on the roof and a sign reading "THE DAIRY BAR". Three picnic tables are on the grass next to the stand.
W: a wooden fence
W: a closed white stand with shutters over the window
W: a banner reading "SEE YOU IN APRIL"
W: a large ice cream cone on the roof with snow on top
TW: a snowmobile
PW: A small white ice cream stand, shuttered for the season, with a big cone on the roof and a snowy lawn beside it.

== main-16 @ 0 350
S: a tall roadside sign reading "PINE VIEW MOTEL" with a vacancy light
S: a long one-story motel with blue doors
S: a row of tall pine trees
S: a gravel parking lot
S: an ice machine by the office
S: a speed limit sign reading "SPEED LIMIT 30"
TS: a trailer in the parking lot
TS: a man carrying luggage
PS: A long one-story motel with blue doors, in front of a row of tall pine trees. A roadside sign reads "PINE VIEW MOTEL" and a speed limit sign reads "SPEED LIMIT 30".
W: a speed limit sign "SPEED LIMIT 30"
W: a roadside sign "PINE VIEW MOTEL" with a lit "NO VACANCY" light
W: a one-story motel with blue doors
W: pine trees covered in snow
TW: snow-covered cars in the lot
PW: At the edge of town, the "PINE VIEW MOTEL" sign stands next to the road, with the motel's blue doors and the pines behind it.

# --- Church Street, west to east from the green (y = 185) ----------------------------------
== church-01 @ 22 185
S: a white town hall with a clock tower
S: a sign reading "ASHFORD TOWN HALL"
S: a granite war memorial obelisk
S: a bronze plaque with names
S: a row of flags
S: a glass-fronted bulletin board
TS: people at the memorial
TS: a police car
PS: A white town hall with a clock tower and a sign reading "ASHFORD TOWN HALL". A granite war memorial obelisk stands in front of the building, next to a glass-fronted bulletin board.
W: a granite obelisk
W: a white clapboard town hall with a clock tower
W: a sign "ASHFORD TOWN HALL"
W: a bulletin board
W: icicles hanging from the eaves
TW: a parked car
TW: a woman in a long coat
PW: The granite war memorial obelisk is in front of the white town hall, and its clock tower rises above the roof.

== church-02 @ 45 185
S: a white octagonal gazebo with a green roof
S: string lights around the gazebo
S: a stone path across the green
S: a granite bench with the inscription "IN MEMORY OF RUTH ADAMS"
S: a tall pine tree
S: an old cannon on a stone base
TS: a band playing in the gazebo
TS: a family having a picnic
PS: A white octagonal gazebo with a green roof stands in the middle of the town green. A granite bench with the inscription "IN MEMORY OF RUTH ADAMS" is next to a tall pine tree.
W: a tall pine tree decorated with lights
W: a white gazebo with a snowy roof
W: a granite bench reading "IN MEMORY OF RUTH ADAMS"
W: an old cannon
TW: kids sledding
PW: An octagonal gazebo on the snowy town green, next to a decorated pine tree and an old cannon.
XW: The granite bench in memory of Ruth Adams stands under the decorated pine, its seat covered in snow.

== church-03 @ 70 185
S: a flower shop with a green door and a sign reading "BLOOM & BRANCH"
S: buckets of sunflowers on the sidewalk
S: a wooden bench painted pink
S: a window box with petunias
S: a white picket fence
S: a street lamp
TS: a woman carrying a bouquet
TS: a delivery van
PS: A flower shop with a green door and a sign reading "BLOOM & BRANCH", with buckets of sunflowers out front. A pink wooden bench stands next to a white picket fence.
W: a street lamp with a red bow
W: a pink bench
W: a flower shop called "BLOOM & BRANCH" with poinsettias in the window
W: empty window boxes
W: a white picket fence
TW: a parked car
PW: The "BLOOM & BRANCH" flower shop with a green door, next to a pink bench and a white picket fence.

== church-04 @ 92 185
S: a gray Victorian house converted into an antique shop
S: a sign reading "YESTERDAY'S ATTIC ANTIQUES"
S: three rocking chairs on the porch
S: an old red sleigh in the side yard
S: a tall lilac bush
S: a gravel driveway
TS: a man looking at the rocking chairs
TS: an SUV in the driveway
PS: A gray Victorian house with three rocking chairs on the porch and a sign reading "YESTERDAY'S ATTIC ANTIQUES". An old red sleigh sits in the side yard next to a lilac bush.
W: an old red sleigh full of pine branches
W: a gray Victorian house with a porch
W: a hanging sign reading "YESTERDAY'S ATTIC"
W: a bare lilac bush
TW: a person scraping a windshield
PW: The antique shop in the gray Victorian house, with an old red sleigh in the yard and the sign "YESTERDAY'S ATTIC" by the porch.

== church-05 @ 118 185
S: a yellow Victorian house with a turret
S: a sign on the lawn reading "DR. ELLIS FAMILY DENTISTRY"
S: a wheelchair ramp with a wooden railing
S: a hedge along the sidewalk
S: a birdbath
S: a tall birch tree
TS: a patient walking up the ramp
TS: a parked silver minivan
PS: A yellow Victorian house with a turret and a lawn sign reading "DR. ELLIS FAMILY DENTISTRY". A wheelchair ramp with a wooden railing leads to the porch, and a birch tree stands next to a birdbath.
W: a white birch tree without leaves
W: a yellow house with a round turret
W: a snowbank covering the lawn sign
W: a wooden ramp
TW: a car in the driveway
PW: A yellow Victorian house with a round turret and a wooden ramp, next to a bare white birch.

== church-06 @ 140 185
S: a coffee shop with a sign reading "BEAN THERE COFFEE"
S: a mural of giant coffee cups and mountains on the side wall
S: a sidewalk chalkboard reading "ICED LATTE"
S: two metal chairs and a small table
S: a bike rack shaped like a coffee cup
S: a utility pole
TS: a cyclist
TS: a man drinking coffee at the table
PS: A coffee shop with a sign reading "BEAN THERE COFFEE" and a mural of giant coffee cups and mountains on the side wall. A bike rack shaped like a coffee cup is next to the door.
W: a utility pole
W: a mural of coffee cups and mountains
W: a coffee shop called "BEAN THERE COFFEE"
W: a chalkboard reading "HOT CIDER"
W: a bike rack shaped like a cup
TW: a woman in a knit hat
TW: a car passing
PW: The mural of coffee cups and mountains on the wall of "BEAN THERE COFFEE", with the cup-shaped bike rack in front.

== church-07 @ 166 185
S: a long brick school building with big windows
S: a sign reading "ASHFORD ELEMENTARY SCHOOL"
S: a yellow school zone sign
S: a crosswalk with white stripes
S: a flagpole
S: a chain-link fence around the playground
TS: a yellow school bus
TS: children with backpacks
PS: A long brick school building with a sign reading "ASHFORD ELEMENTARY SCHOOL". A yellow school zone sign stands next to the crosswalk, and a flagpole is in front of the school.
W: a chain-link fence
W: a flagpole
W: a brick school with a sign reading "ASHFORD ELEMENTARY"
W: a yellow school zone sign
W: paper snowflakes in the windows
TW: parents with children
TW: a school bus
PW: The "ASHFORD ELEMENTARY SCHOOL" building, long and brick, with a school zone sign by the crosswalk.

== church-08 @ 190 185
S: a playground with a red slide and swings
S: a basketball court with two hoops
S: a wooden sign reading "CHURCH STREET PLAYGROUND"
S: a water fountain
S: a green park bench
S: a tall maple tree
TS: kids on the swings
TS: a dog running
PS: A playground with a red slide and swings next to a basketball court with two hoops. A wooden sign reads "CHURCH STREET PLAYGROUND".
W: a green bench
W: a snow-covered playground with a red slide
W: basketball hoops without nets
W: a wooden sign reading "CHURCH STREET PLAYGROUND"
W: a bare maple tree
TW: a man walking a dog
PW: The red slide and the swings of the playground stick out of the snow, next to an unplowed basketball court.

== church-09 @ 215 185
S: a large white inn with black shutters and a wide porch
S: a hanging sign reading "THE HAWTHORN INN"
S: two brass lanterns by the door
S: a hawthorn tree
S: a stone wall with a gap for the driveway
S: flower boxes on the porch railing
TS: guests sitting on the porch
TS: a taxi in the driveway
PS: A large white inn with black shutters, a wide porch and a hanging sign reading "THE HAWTHORN INN". Two brass lanterns hang by the door, and a hawthorn tree stands next to a stone wall.
W: a stone wall
W: a white inn with black shutters
W: a hanging sign covered with frost
W: two lanterns by the door with evergreen garlands
W: a hawthorn tree with red berries
TW: a car with skis on the roof
PW: A big white inn with black shutters, evergreen garlands and two lanterns around the door, and a stone wall along the street.

== church-10 @ 240 185
S: a dark green wooden tavern with a sign reading "THE RUSTY LANTERN TAVERN"
S: a chalkboard reading "TRIVIA TUESDAY"
S: a green street sign reading "ELM ST"
S: a stop sign
S: a fire hydrant
S: a wooden barrel planter
TS: people on the patio
TS: a motorcycle at the curb
PS: A dark green tavern with a sign reading "THE RUSTY LANTERN TAVERN" at the corner, next to a stop sign and a green street sign reading "ELM ST".
W: a stop sign
W: a street sign "ELM ST"
W: a dark green tavern, "THE RUSTY LANTERN TAVERN"
W: a chalkboard reading "SOUP OF THE DAY"
W: a fire hydrant with a red flag marker
TW: a pickup truck
PW: On the corner of Elm Street is the green tavern with the sign "THE RUSTY LANTERN TAVERN", next to a stop sign.
XW: A wooden barrel planter full of snow sits next to the tavern door.

# --- Mill Road, east to west along the brook (y = 0) ---------------------------------------
== mill-01 @ -20 0
S: an arched stone bridge over a brook
S: a bronze plaque reading "ASHFORD BROOK BRIDGE 1891"
S: a low stone parapet
S: willow trees along the water
S: a narrow sidewalk with a metal railing
TS: a fisherman on the bank
TS: a car crossing the bridge
PS: An arched stone bridge over a brook with a bronze plaque reading "ASHFORD BROOK BRIDGE 1891". Willow trees grow along the water next to the bridge.
W: a narrow sidewalk with a metal railing
W: a stone bridge over a partly frozen brook
W: a plaque reading "ASHFORD BROOK BRIDGE 1891"
W: bare willow trees
TW: a truck crossing the bridge
PW: The old arched stone bridge with its "ASHFORD BROOK BRIDGE 1891" plaque; the brook below is frozen at the edges.

== mill-02 @ -42 0
S: a large wooden waterwheel
S: a four-story red brick mill building
S: white painted letters reading "ASHFORD MILL 1842"
S: a tall brick chimney
S: a millrace channel with rushing water
S: a wooden footbridge
TS: tourists taking photos
TS: a parked tour bus
PS: A four-story red brick mill with white letters reading "ASHFORD MILL 1842" and a large wooden waterwheel next to it. A tall brick chimney rises behind the mill.
W: a brick chimney
W: a red brick mill with "ASHFORD MILL 1842" painted on the wall
W: a waterwheel coated with ice
W: a wooden footbridge
TW: a man taking photos
PW: The waterwheel is frozen in ice beside the old brick mill with "ASHFORD MILL 1842" in white letters.
XW: From left to right, the three main features are: 1. A wooden footbridge over the millrace, 2. A frozen waterwheel, 3. A tall brick chimney.

== mill-03 @ -68 0
S: a brick building with large arched windows
S: a sign reading "MILLRACE BREWING CO."
S: a beer garden with picnic tables and string lights
S: stacked wooden barrels
S: a row of hop vines on a trellis
S: a gravel path
TS: people drinking at the picnic tables
TS: a food truck
PS: A brick building with large arched windows and a sign reading "MILLRACE BREWING CO.". Next to it is a beer garden with picnic tables under string lights.
XS: From left to right, the three main features are: 1. Stacked wooden barrels, 2. A trellis with hop vines, 3. A gravel path.
W: stacked wooden barrels
W: a brick brewery with arched windows and the sign "MILLRACE BREWING CO."
W: an empty beer garden with stacked picnic tables
W: a bare trellis
TW: a delivery truck
TW: two people smoking outside
PW: "MILLRACE BREWING CO." is in the brick building with arched windows; its beer garden is closed for the winter.

== mill-04 @ -90 0
S: a wooden bus shelter with a shingled roof
S: a bus stop sign reading "ROUTE 4"
S: a small riverside park with picnic tables
S: a wooden sign reading "BROOKSIDE PARK"
S: a trash can and a recycling bin
S: a big weeping willow
TS: a bus at the stop
TS: a jogger
PS: A wooden bus shelter with a shingled roof next to a small riverside park. A wooden sign reads "BROOKSIDE PARK" and a big weeping willow hangs over the picnic tables.
W: a big willow tree with bare hanging branches
W: a sign reading "BROOKSIDE PARK"
W: a wooden bus shelter with a snowy shingled roof
W: a bus stop sign "ROUTE 4"
TW: a woman waiting for the bus
PW: A wooden bus shelter across from the snowy "BROOKSIDE PARK" sign, under a bare weeping willow.

== mill-05 @ -115 0
S: a cinder block garage with two roll-up doors
S: a sign reading "DEAN'S AUTO REPAIR"
S: a stack of old tires
S: a soda vending machine
S: a chain-link fence
S: a utility pole with a transformer
TS: a car on a lift
TS: a mechanic
PS: A cinder block garage with two roll-up doors and a sign reading "DEAN'S AUTO REPAIR". A stack of old tires is next to a soda vending machine.
W: a utility pole with a transformer
W: a chain-link fence
W: a garage with two roll-up doors, "DEAN'S AUTO REPAIR"
W: a pile of tires under snow
W: a vending machine
TW: several cars waiting for repair
PW: "DEAN'S AUTO REPAIR", a block garage with two roll-up doors, with a pile of tires and a vending machine by the office door.

== mill-06 @ -140 0
S: a big red barn with a sign reading "ASHFORD FARM & FEED"
S: a tall metal grain silo
S: pallets of bagged soil
S: a loading dock
S: a wooden split-rail fence
S: a row of garden sheds for sale
TS: a pickup truck at the loading dock
TS: a farmer carrying feed bags
PS: A big red barn with a sign reading "ASHFORD FARM & FEED" and a tall metal grain silo next to it. A row of garden sheds for sale stands along a split-rail fence.
W: a metal silo
W: a red barn with the sign "ASHFORD FARM & FEED"
W: stacked bags of rock salt on pallets
W: a split-rail fence
W: garden sheds
TW: a truck with a plow
PW: A red barn feed store, "ASHFORD FARM & FEED", with a grain silo behind it and garden sheds along the fence.

== mill-07 @ -162 0
S: a yellow farmhouse with a wraparound porch
S: a white picket fence
S: a black mailbox with the number "214"
S: a porch swing
S: a vegetable garden
S: a large sugar maple
TS: a dog on the porch
TS: a red car in the driveway
PS: A yellow farmhouse with a wraparound porch behind a white picket fence. A black mailbox with the number "214" is next to the gate, and a large sugar maple shades the yard.
W: a large bare maple
W: a yellow farmhouse with a porch
W: a picket fence half buried in snow
W: a mailbox on a wooden post
TW: a kid with a sled
PW: A yellow farmhouse with a wraparound porch, a snowy picket fence and a big bare maple.

== mill-08 @ -188 0
S: a small blue Cape Cod house with white trim
S: a huge weeping willow in the front yard
S: a fieldstone wall
S: a red front door with a brass knocker
S: a birdhouse on a pole
S: a wooden sign reading "THE HOLLISTERS"
TS: a woman gardening
TS: a minivan
PS: A small blue Cape Cod house with white trim and a red front door behind a fieldstone wall. A huge weeping willow is in the front yard next to a birdhouse on a pole.
W: a birdhouse on a pole
W: a blue house with a red door
W: a wooden name sign "THE HOLLISTERS"
W: a stone wall
W: a bare willow tree
TW: a parked car
PW: A little blue cape with a red door and a name sign reading "THE HOLLISTERS", behind a stone wall.

== mill-09 @ -210 0
S: a community garden with raised wooden beds
S: a wooden arbor with a sign reading "ASHFORD COMMUNITY GARDEN"
S: a tool shed painted green
S: a rain barrel
S: tall sunflowers
S: a wire fence
TS: gardeners working in the beds
TS: a bicycle leaning on the fence
PS: A community garden with raised wooden beds behind a wire fence. A wooden arbor with a sign reading "ASHFORD COMMUNITY GARDEN" marks the entrance, next to a green tool shed.
W: a wire fence
W: a wooden arbor reading "ASHFORD COMMUNITY GARDEN"
W: raised beds under snow
W: a green shed
TW: a person walking
PW: The arbor reading "ASHFORD COMMUNITY GARDEN" and a green tool shed, with the raised beds hidden under snow.

== mill-10 @ -235 0
S: a baseball field with a chain-link backstop
S: a scoreboard reading "MILL FIELD"
S: metal bleachers
S: a dugout with a green roof
S: a concession stand
S: a row of tall light poles
TS: players on the field
TS: parked cars along the road
PS: A baseball field with a chain-link backstop and metal bleachers. A scoreboard reads "MILL FIELD" next to a dugout with a green roof.
W: tall light poles
W: a scoreboard under a tarp
W: a snowy baseball field with a chain-link backstop
W: bleachers
TW: a person on skis
PW: The snowed-in baseball field with a chain-link backstop, empty bleachers and tall light poles.

# --- Elm Street, south to north from Church Street (x = 260) -------------------------------
== elm-01 @ 260 205
S: a three-story brick apartment building
S: a sign reading "ELM COURT APARTMENTS"
S: a large mural of a red fox on the side wall
S: a row of mailboxes by the entrance
S: a bike rack
S: a small lawn with a dogwood tree
TS: a person walking a dog
TS: a moving truck
PS: A three-story brick apartment building with a sign reading "ELM COURT APARTMENTS" and a large mural of a red fox on the side wall. A dogwood tree stands on the small lawn.
W: a bike rack
W: a mural of a red fox on a brick wall
W: a brick apartment building, "ELM COURT APARTMENTS"
W: a bare dogwood tree
TW: a car with its lights on
PW: The red fox mural on the side of the "ELM COURT APARTMENTS" building.

== elm-02 @ 260 228
S: a purple Victorian house with a round turret
S: gingerbread trim on the porch
S: a stained glass window above the door
S: a wrought-iron fence with a gate
S: a large hydrangea bush with blue flowers
S: an old-fashioned gas lamp by the gate
TS: a woman on the porch
TS: a parked white SUV
PS: A purple Victorian house with a round turret and gingerbread trim, behind a wrought-iron fence. A hydrangea bush with blue flowers is next to the gate.
W: an old-fashioned lamp by the gate
W: a purple Victorian with a turret and gingerbread trim
W: a stained glass window
W: an iron fence with a gate
W: a dry hydrangea bush
TW: a car
PW: A purple house with a round turret and lacy gingerbread trim, behind an iron fence with an old gas lamp at the gate.

== elm-03 @ 260 250
S: a small grocery store with a sign reading "ELM STREET MARKET"
S: a window full of posters
S: an ice freezer by the door
S: a newspaper box
S: a bench with an advertisement reading "ASHFORD REALTY"
S: a maple tree
TS: a man carrying groceries
TS: a taxi waiting outside
PS: A small grocery store with a sign reading "ELM STREET MARKET". An ice freezer stands next to the door, and a bench with an advertisement reading "ASHFORD REALTY" is in front of the store.
W: a bench with an ad reading "ASHFORD REALTY"
W: a newspaper box
W: a grocery store, "ELM STREET MARKET", with posters in the window
W: an ice freezer
TW: a woman with a shopping cart
PW: The "ELM STREET MARKET" grocery, a newspaper box and a bench advertising "ASHFORD REALTY" out front.

== elm-04 @ 260 275
S: a low white building with a sign reading "ELM STREET ANIMAL HOSPITAL"
S: a paw print logo on the door
S: a fenced dog run
S: a row of arborvitae
S: a small parking lot
S: a fire hydrant
TS: a man with a puppy
TS: a parked van
PS: A low white building with a sign reading "ELM STREET ANIMAL HOSPITAL" and a paw print logo on the door. A fenced dog run is next to the building.
W: a fire hydrant
W: a white building, "ELM STREET ANIMAL HOSPITAL"
W: a paw print on the door
W: a row of snow-covered arborvitae
TW: a woman carrying a cat carrier
PW: The animal hospital, a low white building with a paw print on the door, next to its fenced dog run.

== elm-05 @ 260 298
S: a gray shingled house with a red door
S: a huge white pine tree
S: a stone chimney
S: a tire swing hanging from a branch
S: a low boxwood hedge
S: a flag with a sailboat
TS: a boy on the tire swing
TS: a blue sedan
PS: A gray shingled house with a red door and a stone chimney, next to a huge white pine tree. A tire swing hangs from a branch of the pine.
W: a tall white pine
W: a tire swing
W: a gray shingled house with a stone chimney and a red door
W: a boxwood hedge covered with snow
TW: a car in the driveway
PW: A gray shingle house with a red door and a stone chimney, next to a huge pine with a tire swing.

== elm-06 @ 260 320
S: a gray stone church with a rose window
S: a sign reading "ST. BRIGID'S CATHOLIC CHURCH"
S: a square bell tower
S: a statue of a saint in a small garden
S: a row of yew bushes
S: a black iron fence
TS: people leaving mass
TS: cars in the parking lot
PS: A gray stone church with a square bell tower and a round rose window. A sign reading "ST. BRIGID'S CATHOLIC CHURCH" stands in front, next to a statue of a saint in a small garden.
W: a black iron fence
W: a stone church with a rose window and a bell tower
W: a sign half covered by snow
W: a statue in the snow
W: a nativity scene
TW: a plow truck
PW: A gray stone church with a bell tower and a round rose window behind a black iron fence.

== elm-07 @ 260 345
S: a stone archway with iron gates
S: an arch sign reading "ELMWOOD CEMETERY"
S: rows of old gravestones
S: a large elm tree
S: a stone wall along the road
S: a granite mausoleum
TS: a funeral car
TS: a man laying flowers
PS: A stone archway with iron gates and the words "ELMWOOD CEMETERY". Rows of old gravestones stretch behind a stone wall, and a granite mausoleum stands under a large elm tree.
W: a stone wall
W: iron gates in a stone arch reading "ELMWOOD CEMETERY"
W: gravestones half buried in snow
W: a mausoleum
W: a leafless elm
TW: a person walking
PW: The gates of "ELMWOOD CEMETERY" under a stone arch, with gravestones poking out of the snow behind the wall.

== elm-08 @ 260 368
S: a tall water tower with "ASHFORD" painted on the tank
S: a chain-link fence with barbed wire
S: a yellow sign reading "DEAD END"
S: a gravel turnaround
S: a row of birch trees
S: a small pump house
TS: a utility truck
TS: a jogger
PS: A tall water tower with "ASHFORD" painted on the tank, behind a chain-link fence. A yellow "DEAD END" sign stands at the end of the street, next to a row of birch trees.
W: a row of white birch trees
W: a yellow "DEAD END" sign
W: a chain-link fence
W: a water tower with "ASHFORD" on the tank
W: a small pump house
TW: a snowplow turning around
PW: At the dead end of Elm Street are the water tower with "ASHFORD" on the tank and a pump house behind a fence.
XW: A plowed gravel turnaround at the end of the road, with a row of birches behind the chain-link fence.
"""


def parse_places(text):
    """The hand-written block above as a list of dicts (one per place, in order)."""
    places, cur = [], None
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("=="):
            key, pos = line[2:].split("@")
            x, y = (float(v) for v in pos.split())
            cur = {"key": key.strip(), "x": x, "y": y}
            places.append(cur)
            continue
        tag, value = line.split(":", 1)
        value = value.strip()
        if tag in ("S", "TS", "W", "TW"):
            cur.setdefault(tag, []).append(value)
        elif tag in ("PS", "XS", "PW", "XW"):
            cur[tag] = value
        else:
            raise ValueError(f"unknown tag {tag!r} in {raw!r}")
    return places


NUMBER_WORDS = {3: "three", 4: "four", 5: "five"}


def cap(phrase):
    return phrase[0].upper() + phrase[1:]


def enumerate_items(items, style, right_to_left=False):
    """A VLM-style caption of `items` (already in viewing order) in one of five styles."""
    if right_to_left:
        items = list(reversed(items))
    direction = "From right to left" if right_to_left else "From left to right"
    n = len(items)
    items = [cap(i) for i in items]
    if style == 0:
        body = "; ".join(f"{k}. {i}" for k, i in enumerate(items, 1)) + "."
        return f"{direction}, the features are: {body}"
    if style == 1:
        body = ", ".join(f"{k}) {i}" for k, i in enumerate(items, 1)) + "."
        return f"{direction}, the {NUMBER_WORDS.get(n, 'main')} main features are: {body}"
    if style == 2:
        body = " ".join(f"{k}. {i}." for k, i in enumerate(items, 1))
        return f"{direction}, the main features include: {body}"
    if style == 3:
        parts = [f"{k}. {i}" for k, i in enumerate(items, 1)]
        body = ", ".join(parts[:-1]) + f", and {parts[-1]}."
        return f"{direction}, the features are: {body}"
    body = ", ".join(f"{k}. {i}" for k, i in enumerate(items, 1)) + "."
    return f"{direction}, the {NUMBER_WORDS.get(n, 'main')} main features are: {body}"


def with_transient(items, transient, at):
    """`items` with one transient item slipped in at position `at` (clamped)."""
    items = list(items)
    if transient:
        items.insert(min(at, len(items)), transient)
    return items


def summer_frames(p, i):
    s, ts = p["S"], p.get("TS", [])
    frames = [
        enumerate_items(with_transient(s[:3], ts[0] if ts else None, 1 + i % 3), i % 5),
        enumerate_items(with_transient(s[3:], ts[1] if len(ts) > 1 else None, i % 4), (i + 2) % 5),
        p["PS"],
    ]
    if "XS" in p:
        frames.append(p["XS"])
    return frames


def winter_frames(p, i, borrowed):
    """`borrowed`: a transient seen at another place in summer (the same delivery van or
    school bus doing its round), as in Street360Loc's changed-conditions queries."""
    w, tw = p["W"], p.get("TW", []) + [borrowed]
    half = (len(w) + 1) // 2
    frames = [
        p["PW"],
        enumerate_items(with_transient(w[:half], tw[0] if tw else None, i % 3),
                        (i + 3) % 5, right_to_left=(i % 4 == 1)),
    ]
    rest = with_transient(w[half:], tw[1], 1)
    if len(tw) > 2:
        rest = with_transient(rest, tw[2], len(rest))
    if rest:
        frames.append(enumerate_items(rest, (i + 1) % 5) if len(rest) > 1 else cap(rest[0]) + ".")
    if "XW" in p:
        frames.append(p["XW"])
    return frames


def borrowed_transient(places, i):
    """A summer transient of a place 17 positions on (another street, far away)."""
    other = places[(i + 17) % len(places)]
    return other["TS"][0]


def location(x, y):
    return {"lat": round(ORIGIN_LAT + y / M_PER_DEG_LAT, 7),
            "lon": round(ORIGIN_LON + x / M_PER_DEG_LON, 7)}


def main():
    root = Path(__file__).resolve().parent.parent
    places = parse_places(PLACES)
    keys = [p["key"] for p in places]
    assert len(keys) == len(set(keys)) == 44, "44 distinct places"
    # Consecutive places along a street are 15-40 m apart, and no two places are closer.
    for a in places:
        for b in places:
            if a is not b:
                d = math.hypot(a["x"] - b["x"], a["y"] - b["y"])
                assert d >= 15, f"{a['key']} and {b['key']} are only {d:.1f} m apart"
    rng = random.Random(2024)
    out = root / "docs" / "examples"
    with open(out / "demo-summer.jsonl", "w") as fs, open(out / "demo-winter.jsonl", "w") as fw:
        for i, p in enumerate(places):
            line = {"place": p["key"], "traversal": "demo-summer",
                    "location": location(p["x"], p["y"]),
                    "frames": [{"description": d} for d in summer_frames(p, i)]}
            fs.write(json.dumps(line, ensure_ascii=False) + "\n")
            # Winter: the same place seen again, a few metres off (GPS noise, other lane).
            r, a = rng.uniform(1.5, 4.0), rng.uniform(0, 2 * math.pi)
            line = {"place": p["key"], "traversal": "demo-winter",
                    "location": location(p["x"] + r * math.cos(a), p["y"] + r * math.sin(a)),
                    "frames": [{"description": d}
                               for d in winter_frames(p, i, borrowed_transient(places, i))]}
            fw.write(json.dumps(line, ensure_ascii=False) + "\n")
    print(f"wrote {len(places)} places to {out}/demo-summer.jsonl and demo-winter.jsonl")


if __name__ == "__main__":
    main()
